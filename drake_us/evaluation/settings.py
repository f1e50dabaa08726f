"""What the evaluation trains and measures: training settings (part of the model-cache key) and
measurement settings, with the full-run defaults and the ``--quick`` preset."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from drake_us.skills import recipe
from drake_us.skills.mae import MaeConfig
from drake_us.skills.mc import OBJECTIVES
from drake_us.skills.patches import FIXED_METHODS
from drake_us.skills.training import MaeTrainConfig

PAPER_MC_SAMPLES = (50, 100, 200, 500, 1000, 2000, 5000, 10000)
SIGMAS = (1.0, 2.0, 3.0)
READINGS = ("mass", "literal")


class SettingsError(ValueError):
    """An evaluation setting is out of range."""


@dataclass(frozen=True)
class TrainSettings:
    """How each task's model is trained (all of it enters the cache key).

    mae: MAE sizes and feature; mae_train: its optimisation; mae_max_images: the MAE sees at
    most this many evenly spaced training frames (the GMM and MC use every training frame).
    The defaults are the training recipe of the shipped model (:mod:`drake_us.skills.recipe`).
    components/n_init/reg_covar: the image-only GMM policy (the paper: K = 16); gmm_max_nodes:
    both GMMs are fitted on at most this many evenly spaced training nodes (None: all).
    state_components: K of the state-conditioned policy ``(v_t, w_t) -> w_{t+1}`` (60-D nodes).
    fixed_patches: how the 40 inference patches are chosen (``select_fixed_indices``).
    mc_epochs/mc_hidden/mc_objective: the MC scorer (the recipe's objective by default;
    ``kernel``, ``similarity`` or ``infonce``: drake_us.skills.mc).
    """

    mae: MaeConfig = field(default_factory=lambda: recipe.MAE_RECIPE)
    mae_train: MaeTrainConfig = field(default_factory=lambda: recipe.MAE_TRAIN_RECIPE)
    mae_max_images: int | None = recipe.MAE_MAX_IMAGES
    components: int = 16
    n_init: int = recipe.GMM_N_INIT
    reg_covar: float = recipe.GMM_REG_COVAR
    fixed_patches: str = recipe.FIXED_PATCHES
    gmm_max_nodes: int | None = recipe.GMM_MAX_NODES
    state_components: int = 16
    mc_epochs: int = recipe.MC_EPOCHS
    mc_hidden: tuple[int, ...] = recipe.MC_HIDDEN
    mc_objective: str = recipe.MC_OBJECTIVE

    def __post_init__(self) -> None:
        if self.components < 1 or self.state_components < 1 or self.n_init < 1:
            raise SettingsError("components, state_components and n_init must be >= 1")
        if self.mc_epochs < 1:
            raise SettingsError(f"mc_epochs must be >= 1, got {self.mc_epochs}")
        if self.mae_max_images is not None and self.mae_max_images < 16:
            raise SettingsError(f"mae_max_images must be >= 16, got {self.mae_max_images}")
        if self.mc_objective not in OBJECTIVES:
            raise SettingsError(f"mc_objective must be one of {', '.join(OBJECTIVES)}, got "
                                f"{self.mc_objective!r}")
        if self.fixed_patches not in FIXED_METHODS:
            raise SettingsError(f"fixed_patches must be one of {', '.join(FIXED_METHODS)}, got "
                                f"{self.fixed_patches!r}")
        if not self.reg_covar > 0:
            raise SettingsError(f"reg_covar must be > 0, got {self.reg_covar}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mc_hidden"] = list(self.mc_hidden)
        return d


@dataclass(frozen=True)
class MeasureSettings:
    """What is measured on the test frames.

    mc_samples: the MC baseline's N values (the paper's table: 50 .. 10,000).
    sigmas, readings: the GMM rows (m-sigma region, DESIGN.md point 4's two readings).
    fps_frames: test frames timed per method at batch one (evenly spaced over the test set).
    mc_fps_budget: an MC row is timed on ``min(fps_frames, max(mc_fps_min_frames,
        mc_fps_budget // N))`` frames, so large N stays tractable (said in the outputs).
    eval_frames: every method's errors on the same at most this many evenly spaced test frames
        (None: all); best-of-N scoring costs N network passes per frame, so the full run
        subsamples -- for every row alike.
    knn: also the k-NN references (k = ``knn_k``) on 32x32 pixels and on the 40-D features
        (DESIGN.md point 8).
    state_variant: also evaluate the state-conditioned policy (the paper's formulation).
    tsne_nodes, tsne_iter: training nodes in the t-SNE picture, t-SNE iterations (>= 250).
    timing_threads: torch intra-op threads while timing (None: leave as is).
    seed: seeds MC candidate sampling, t-SNE and subsampling.
    """

    mc_samples: tuple[int, ...] = PAPER_MC_SAMPLES
    sigmas: tuple[float, ...] = SIGMAS
    readings: tuple[str, ...] = READINGS
    fps_frames: int = 200
    mc_fps_budget: int = 200_000
    mc_fps_min_frames: int = 10
    eval_frames: int | None = 2000
    knn: bool = True
    knn_k: int = 10
    state_variant: bool = True
    tsne_nodes: int = 2000
    tsne_iter: int = 1000
    timing_threads: int | None = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.mc_samples or any(not 1 <= n <= 100_000 for n in self.mc_samples):
            raise SettingsError(f"mc_samples must be non-empty values in 1..100000, got "
                                f"{self.mc_samples}")
        if not self.sigmas or any(not s > 0 for s in self.sigmas):
            raise SettingsError(f"sigmas must be positive, got {self.sigmas}")
        bad = [r for r in self.readings if r not in READINGS]
        if not self.readings or bad:
            raise SettingsError(f"readings must be among {READINGS}, got {self.readings}")
        if self.fps_frames < 1 or self.mc_fps_min_frames < 1 or self.mc_fps_budget < 1:
            raise SettingsError("fps_frames, mc_fps_min_frames, mc_fps_budget must be >= 1")
        if self.eval_frames is not None and self.eval_frames < 1:
            raise SettingsError(f"eval_frames must be >= 1, got {self.eval_frames}")
        if self.knn_k < 1:
            raise SettingsError(f"knn_k must be >= 1, got {self.knn_k}")
        if self.tsne_nodes < 0:
            raise SettingsError(f"tsne_nodes must be >= 0, got {self.tsne_nodes}")
        if self.tsne_iter < 250:
            raise SettingsError(f"tsne_iter must be >= 250 (sklearn), got {self.tsne_iter}")
        if self.timing_threads is not None and self.timing_threads < 1:
            raise SettingsError(f"timing_threads must be >= 1, got {self.timing_threads}")

    def mc_fps_frames(self, n: int) -> int:
        return int(min(self.fps_frames, max(self.mc_fps_min_frames, self.mc_fps_budget // n)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def full_settings() -> tuple[TrainSettings, MeasureSettings]:
    """The full run's defaults (sized for the 53.5k-frame benchmark on a 2-core CPU)."""
    return TrainSettings(), MeasureSettings()


def quick_settings() -> tuple[TrainSettings, MeasureSettings]:
    """Small training and a subset of N for the generated ``--quick`` set (CI)."""
    mae = replace(recipe.MAE_RECIPE, embed_dim=32, depth=1, num_heads=2, decoder_dim=32,
                  decoder_depth=1, decoder_heads=2)
    train = TrainSettings(mae=mae, mae_train=MaeTrainConfig(epochs=2, batch_size=32),
                          mae_max_images=192, components=8, n_init=1, state_components=4,
                          mc_epochs=3, mc_hidden=(64,))
    measure = MeasureSettings(mc_samples=(50, 200, 1000), fps_frames=20, mc_fps_budget=20_000,
                              mc_fps_min_frames=5, eval_frames=None, tsne_nodes=150,
                              tsne_iter=250)
    return train, measure


def with_overrides(train: TrainSettings, measure: MeasureSettings, **kw: Any
                   ) -> tuple[TrainSettings, MeasureSettings]:
    """Replace fields by name (``None`` values are ignored); unknown names are an error."""
    t_names = set(TrainSettings.__dataclass_fields__)
    m_names = set(MeasureSettings.__dataclass_fields__)
    tk = {k: v for k, v in kw.items() if v is not None and k in t_names}
    mk = {k: v for k, v in kw.items() if v is not None and k in m_names}
    unknown = set(k for k, v in kw.items() if v is not None) - t_names - m_names
    if unknown:
        raise SettingsError(f"unknown settings {sorted(unknown)}")
    return replace(train, **tk), replace(measure, **mk)
