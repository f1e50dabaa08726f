"""The skill model directory: MAE encoder + GMM skill policy + MC baseline, saved and loaded safely.

A model directory holds (docs/skills.md has the full format):

- ``config.json``: format name/version, MAE config, policy and MC settings, and the target kind
  (``"target": {"kind": "absolute" | "relative" | "goal", "horizon_s": null | H}``; a file
  without it is ``absolute``, the paper's, as every model before the option);
- ``encoder.pt``: the MAE state dict (tensors only) and the fixed inference patch indices,
  read with ``torch.load(weights_only=True)``;
- ``encoder.npz`` (optional; written by every ``save``): the same weights arranged for the numpy
  inference encoder (``drake_us.skills.inference``), read with ``allow_pickle=False``. When
  present, loading a model does not import torch (``encoder.pt`` is read when the torch module is
  asked for: training, saving);
- ``policy.npz`` / ``mc.npz``: GMM and MC parameters, read with ``allow_pickle=False``;
- ``metadata.json``: data-set hash, split, seed, package version, training report;
- ``manifest.json``: SHA-256 of every other file.

:meth:`SkillModel.load` checks the manifest (a changed, missing or extra file is refused), the
format version, every array's shape/dtype/finiteness and the mixture's positive definiteness,
and raises :class:`ModelLoadError` naming the file and the problem. The manifest detects
corruption and accidental edits; it is not a signature against a deliberate forger.
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us import __version__
from drake_us.skills.gmr import MixtureError
from drake_us.skills.inference import InferenceError, NumpyMaeEncoder
from drake_us.skills.mae_config import MaeConfig, MaeConfigError
from drake_us.skills.patches import PatchError
from drake_us.skills.policy import GmmSkillPolicy, PolicyError, SkillPrediction
from drake_us.skills.targets import TargetError, check_target

FORMAT_NAME = "drake_us.skills"
FORMAT_VERSION = 1
FILES = ("config.json", "encoder.pt", "policy.npz", "metadata.json")
OPTIONAL_FILES = ("mc.npz", "encoder.npz")
MANIFEST = "manifest.json"


class ModelLoadError(ValueError):
    """A model directory is missing, tampered with, corrupted or incompatible."""


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


@dataclass
class SkillModel:
    """Encoder + policy (+ MC baseline) with the prediction step of the online stage.

    ``predict(images)`` is image in, ``w`` out (SI units; see :class:`SkillPrediction`).
    ``target`` says what ``w`` is (``drake_us.skills.targets``): ``absolute`` (the paper: the
    ``(q_SP, wrench)`` held now) or ``relative`` (``(q_SP(t)⁻¹ ⊗ q_SP(t + H), wrench(t + H))``,
    ``H = horizon_s``) or ``goal`` (the rotation to the demonstration's still hold and the
    wrench there); for the last two the caller composes the orientation with the measured one.
    """

    #: ``drake_us.skills.mae.MaeEncoder`` (torch) or ``NumpyMaeEncoder`` (loaded models).
    encoder: Any
    policy: GmmSkillPolicy
    #: ``drake_us.skills.mc.McBaseline`` or None.
    mc: Any = None
    metadata: dict[str, Any] = field(default_factory=dict)
    target: str = "absolute"
    horizon_s: float | None = None

    def __post_init__(self) -> None:
        try:
            self.target, self.horizon_s = check_target(self.target, self.horizon_s)
        except TargetError as e:
            raise ModelLoadError(f"SkillModel: {e}") from None
        if self.policy.v_dim_ != self.encoder.dim:
            raise ModelLoadError(f"policy expects {self.policy.v_dim_}-D features, encoder gives "
                                 f"{self.encoder.dim}")
        if self.mc is not None and self.mc.v_dim_ != self.encoder.dim:
            raise ModelLoadError(f"MC expects {self.mc.v_dim_}-D features, encoder gives "
                                 f"{self.encoder.dim}")

    # ------------------------------------------------------------------ online stage
    def features(self, images: NDArray) -> NDArray[np.float64]:
        """``[B, 224, 224]`` uint8 -> ``[B, 40]`` image features."""
        return self.encoder.features(images)

    def predict(self, images: NDArray, w_prev: ArrayLike | None = None,
                m_sigma: float | None = None, reading: str | None = None,
                adapt: bool = True) -> SkillPrediction:
        """The full prediction step for a batch of images (``w_prev`` for the state-conditioned
        variant)."""
        return self.policy.predict(self.encoder.features(images), w_prev, m_sigma, reading, adapt)

    def predict_one(self, image: NDArray[np.uint8], w_prev: ArrayLike | None = None
                    ) -> SkillPrediction:
        """Batch-of-one prediction step (the control loop's call)."""
        v = self.encoder.feature_one(image)[None]
        return self.policy.predict(v, None if w_prev is None else np.asarray(w_prev)[None])

    def predict_mc(self, images: NDArray, n_candidates: int | None = None,
                   rng: np.random.Generator | None = None) -> tuple[NDArray, NDArray]:
        """The MC baseline's prediction ``(w [B, 10], score [B])``."""
        if self.mc is None:
            raise PolicyError("this model has no MC baseline")
        return self.mc.predict(self.encoder.features(images), n_candidates, rng)

    # ------------------------------------------------------------------ persistence
    def save(self, directory: str | Path) -> Path:
        """Write the model directory (created if needed; existing model files are replaced)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
               "mae": self.encoder.model.config.to_dict(),
               "policy": self.policy.settings(),
               "mc": None if self.mc is None else self.mc.settings(),
               "feature_dim": self.encoder.dim,
               "target": {"kind": self.target, "horizon_s": self.horizon_s}}
        (d / "config.json").write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
        import torch

        state = {k: v.detach().cpu().contiguous() for k, v in
                 self.encoder.model.state_dict().items()}
        state["fixed_patch_indices"] = torch.from_numpy(self.encoder.fixed_indices.copy())
        torch.save(state, d / "encoder.pt")
        fast = self.encoder if isinstance(self.encoder, NumpyMaeEncoder) else \
            NumpyMaeEncoder.from_encoder(self.encoder)
        np.savez(d / "encoder.npz", **fast.to_arrays())
        np.savez(d / "policy.npz", **self.policy.get_params_arrays())
        if self.mc is not None:
            np.savez(d / "mc.npz", **self.mc.get_params_arrays())
        elif (d / "mc.npz").exists():
            (d / "mc.npz").unlink()
        meta = dict(self.metadata)
        meta.setdefault("drake_us_version", __version__)
        meta.setdefault("created_utc", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        (d / "metadata.json").write_text(json.dumps(meta, indent=2, sort_keys=True,
                                                    default=_json_default) + "\n")
        names = [*FILES, *(n for n in OPTIONAL_FILES if (d / n).exists())]
        manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                    "sha256": {n: sha256_file(d / n) for n in names}}
        (d / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path, num_threads: int | None = None,
             mc: bool = True) -> SkillModel:
        """Load and validate a model directory; :class:`ModelLoadError` on any problem.

        ``num_threads`` (optional) sets the BLAS threads numpy uses and torch's intra-op
        threads, process-wide (1 is fastest and has the shortest tail at batch one: small
        products split over threads wait on each other when the cores are busy).
        ``mc=False`` leaves the MC baseline out (``mc`` is None; its file is still verified):
        the MC scorer is a torch module, so a model for the GMM policy then loads without torch
        when the directory has ``encoder.npz``.
        """
        d = Path(directory)
        if not d.is_dir():
            raise ModelLoadError(f"{d}: not a model directory (does not exist)")
        manifest = _read_json(d / MANIFEST)
        if manifest.get("format") != FORMAT_NAME:
            raise ModelLoadError(f"{d / MANIFEST}: format {manifest.get('format')!r} is not "
                                 f"{FORMAT_NAME!r}")
        _check_version(manifest.get("format_version"), d / MANIFEST)
        hashes = manifest.get("sha256")
        if not isinstance(hashes, dict):
            raise ModelLoadError(f"{d / MANIFEST}: no 'sha256' table")
        allowed = set(FILES) | set(OPTIONAL_FILES)
        for name in FILES:
            if name not in hashes:
                raise ModelLoadError(f"{d / MANIFEST}: does not list required file {name}")
        for name, digest in hashes.items():
            if name not in allowed:
                raise ModelLoadError(f"{d / MANIFEST}: lists unexpected file {name!r}")
            p = d / name
            if not p.is_file():
                raise ModelLoadError(f"{p}: listed in the manifest but missing")
            if sha256_file(p) != digest:
                raise ModelLoadError(f"{p}: SHA-256 does not match the manifest (file was "
                                     f"modified or corrupted)")
        for name in OPTIONAL_FILES:
            if (d / name).exists() and name not in hashes:
                raise ModelLoadError(f"{d / name}: present but not in the manifest")
        cfg = _read_json(d / "config.json")
        if cfg.get("format") != FORMAT_NAME:
            raise ModelLoadError(f"{d / 'config.json'}: format {cfg.get('format')!r} is not "
                                 f"{FORMAT_NAME!r}")
        _check_version(cfg.get("format_version"), d / "config.json")
        try:
            mae_cfg = MaeConfig.from_dict(cfg.get("mae"))
        except (MaeConfigError, TypeError) as e:
            raise ModelLoadError(f"{d / 'config.json'}: bad 'mae' section: {e}") from e
        if num_threads is not None:
            from threadpoolctl import threadpool_limits

            threadpool_limits(limits=int(num_threads), user_api="blas")

        def torch_encoder():
            if num_threads is not None:
                import torch

                torch.set_num_threads(int(num_threads))
            return _load_encoder(d / "encoder.pt", mae_cfg)

        if "encoder.npz" in hashes:
            try:
                encoder = NumpyMaeEncoder(mae_cfg, _load_npz(d / "encoder.npz"),
                                          torch_loader=torch_encoder)
            except InferenceError as e:
                raise ModelLoadError(f"{d / 'encoder.npz'}: {e}") from e
        else:
            encoder = torch_encoder()
        try:
            policy = GmmSkillPolicy.from_arrays(_settings(cfg, "policy", d),
                                                _load_npz(d / "policy.npz"))
        except (MixtureError, PolicyError, TypeError, ValueError) as e:
            raise ModelLoadError(f"{d / 'policy.npz'}: {e}") from e
        mc_model = None
        if "mc.npz" in hashes and mc:
            from drake_us.skills.mc import McBaseline

            try:
                mc_model = McBaseline.from_arrays(_settings(cfg, "mc", d),
                                                  _load_npz(d / "mc.npz"))
            except (PolicyError, TypeError, ValueError) as e:
                raise ModelLoadError(f"{d / 'mc.npz'}: {e}") from e
        elif "mc.npz" not in hashes and cfg.get("mc") is not None:
            raise ModelLoadError(f"{d / 'config.json'}: has MC settings but mc.npz is absent")
        meta = _read_json(d / "metadata.json")
        if cfg.get("feature_dim") != encoder.dim:
            raise ModelLoadError(f"{d / 'config.json'}: feature_dim {cfg.get('feature_dim')} "
                                 f"does not match the encoder's {encoder.dim}")
        tgt = cfg.get("target", {"kind": "absolute", "horizon_s": None})
        if not isinstance(tgt, dict) or set(tgt) != {"kind", "horizon_s"}:
            raise ModelLoadError(f"{d / 'config.json'}: 'target' must be an object with 'kind' "
                                 f"and 'horizon_s', got {tgt!r}")
        try:
            kind, horizon = check_target(tgt["kind"], tgt["horizon_s"])
        except TargetError as e:
            raise ModelLoadError(f"{d / 'config.json'}: {e}") from None
        return cls(encoder=encoder, policy=policy, mc=mc_model, metadata=meta, target=kind,
                   horizon_s=horizon)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _check_version(v: Any, where: Path) -> None:
    if not isinstance(v, int) or isinstance(v, bool):
        raise ModelLoadError(f"{where}: format_version missing or not an integer")
    if v != FORMAT_VERSION:
        raise ModelLoadError(f"{where}: format_version {v} is not supported (this drake_us "
                             f"reads version {FORMAT_VERSION})")


def _read_json(p: Path) -> dict:
    if not p.is_file():
        raise ModelLoadError(f"{p}: missing")
    try:
        obj = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelLoadError(f"{p}: not valid JSON ({e})") from e
    if not isinstance(obj, dict):
        raise ModelLoadError(f"{p}: expected a JSON object")
    return obj


def _settings(cfg: dict, key: str, d: Path) -> dict:
    s = cfg.get(key)
    if not isinstance(s, dict):
        raise ModelLoadError(f"{d / 'config.json'}: missing '{key}' settings")
    return s


def _load_npz(p: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise ModelLoadError(f"{p}: not a readable pickle-free .npz ({e})") from e
    for k, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise ModelLoadError(f"{p}: array {k!r} has non-numeric dtype {a.dtype}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ModelLoadError(f"{p}: array {k!r} contains NaN or inf")
    return arrays


def _load_encoder(p: Path, cfg: MaeConfig):
    """The torch ``MaeEncoder`` of ``encoder.pt`` (imports torch)."""
    import torch

    from drake_us.skills.mae import MaeEncoder, MaskedAutoencoder

    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - unpickling refused or corrupt: one clear error
        raise ModelLoadError(f"{p}: not a weights-only tensor file ({e})") from e
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ModelLoadError(f"{p}: expected a flat mapping of names to tensors")
    idx = state.pop("fixed_patch_indices", None)
    if idx is None:
        raise ModelLoadError(f"{p}: lacks 'fixed_patch_indices'")
    model = MaskedAutoencoder(cfg)
    ref = model.state_dict()
    if set(state) != set(ref):
        missing, extra = sorted(set(ref) - set(state)), sorted(set(state) - set(ref))
        raise ModelLoadError(f"{p}: tensors do not match the MAE config (missing {missing[:5]}, "
                             f"unexpected {extra[:5]})")
    for k, v in state.items():
        if v.shape != ref[k].shape or v.dtype != ref[k].dtype:
            raise ModelLoadError(f"{p}: tensor {k!r} is {v.dtype}{list(v.shape)}, expected "
                                 f"{ref[k].dtype}{list(ref[k].shape)}")
        if not torch.isfinite(v).all():
            raise ModelLoadError(f"{p}: tensor {k!r} contains NaN or inf")
    model.load_state_dict(state)
    try:
        return MaeEncoder(model, idx.numpy())
    except PatchError as e:
        raise ModelLoadError(f"{p}: {e}") from e

