"""The numpy inference encoder (drake_us.skills.inference) against the torch MAE, the model
directory's encoder.npz, loading without torch, and the χ² quantile of the m-sigma radius."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from drake_us.skills.inference import InferenceError, NumpyMaeEncoder
from drake_us.skills.mae import MaeConfig, MaeEncoder, MaskedAutoencoder
from drake_us.skills.model import MANIFEST, ModelLoadError, SkillModel, sha256_file
from drake_us.skills.patches import select_fixed_indices
from drake_us.skills.policy import GmmSkillPolicy, chi2_quantile


def _encoder(feature: str, seed: int = 0) -> MaeEncoder:
    import torch

    torch.manual_seed(seed)
    cfg = MaeConfig(embed_dim=32, depth=2, num_heads=4, decoder_dim=32, feature=feature)
    model = MaskedAutoencoder(cfg)
    with torch.no_grad():  # non-trivial norms and biases, so every term is exercised
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    imgs = np.random.default_rng(seed).integers(0, 256, (4, 224, 224), dtype=np.uint8)
    return MaeEncoder(model, select_fixed_indices(imgs, method="random", seed=seed))


@pytest.mark.parametrize("feature", ["prenorm", "postnorm", "readout", "decoder_embed",
                                     "linear"])
def test_numpy_encoder_equals_the_torch_encoder(feature, tmp_path):
    enc = _encoder(feature)
    fast = NumpyMaeEncoder.from_encoder(enc)
    imgs = np.random.default_rng(1).integers(0, 256, (5, 224, 224), dtype=np.uint8)
    ref = enc.features(imgs)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(fast.features(imgs, batch_size=2), ref, atol=2e-5 * scale)
    for img in imgs[:2]:
        np.testing.assert_allclose(fast.feature_one(img), enc.feature_one(img),
                                   atol=2e-5 * scale)
    assert fast.dim == enc.dim and fast.feature_one(imgs[0]).dtype == np.float64
    # through a file, as a model directory stores it
    np.savez(tmp_path / "e.npz", **fast.to_arrays())
    with np.load(tmp_path / "e.npz", allow_pickle=False) as z:
        again = NumpyMaeEncoder(fast.config, dict(z))
    np.testing.assert_array_equal(again.features(imgs), fast.features(imgs))
    # a different image gives a different feature (the test could fail)
    assert np.abs(fast.feature_one(imgs[0]) - fast.feature_one(imgs[1])).max() > 1e-3 * scale


def test_encoder_arrays_are_checked_by_name_and_shape():
    fast = NumpyMaeEncoder.from_encoder(_encoder("prenorm"))
    arrays = fast.to_arrays()
    bad = dict(arrays, **{"block1.w_fc1": arrays["block1.w_fc1"][:, :-1]})
    with pytest.raises(InferenceError, match="block1.w_fc1"):
        NumpyMaeEncoder(fast.config, bad)
    with pytest.raises(InferenceError, match="missing"):
        NumpyMaeEncoder(fast.config, {k: v for k, v in arrays.items() if k != "we"})
    nan = dict(arrays, we=np.full_like(arrays["we"], np.nan))
    with pytest.raises(InferenceError, match="'we'"):
        NumpyMaeEncoder(fast.config, nan)
    with pytest.raises(ValueError, match="224, 224"):
        fast.feature_one(np.zeros((224, 200), np.uint8))


def _model_dir(tmp_path):
    enc = _encoder("prenorm")
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (200, 224, 224), dtype=np.uint8)
    v = enc.features(imgs)
    w = np.concatenate([np.tile([1.0, 0, 0, 0], (200, 1)) + 0.05 * rng.normal(size=(200, 4)),
                        rng.normal(size=(200, 6))], axis=1)
    w[:, :4] /= np.linalg.norm(w[:, :4], axis=1, keepdims=True)
    policy = GmmSkillPolicy(n_components=2, n_init=1, seed=0).fit(v, w)
    d = SkillModel(encoder=enc, policy=policy).save(tmp_path / "model")
    return d, imgs


def test_saved_model_loads_the_numpy_encoder_and_predicts_the_same(tmp_path):
    d, imgs = _model_dir(tmp_path)
    assert (d / "encoder.npz").is_file()
    assert "encoder.npz" in json.loads((d / MANIFEST).read_text())["sha256"]
    loaded = SkillModel.load(d)
    assert isinstance(loaded.encoder, NumpyMaeEncoder)
    torch_model = SkillModel(encoder=loaded.encoder.torch_encoder, policy=loaded.policy)
    np.testing.assert_allclose(loaded.predict_one(imgs[0]).w, torch_model.predict_one(imgs[0]).w,
                               atol=1e-4)
    # the torch module is there for training and saving: a re-save round-trips
    d2 = loaded.save(tmp_path / "again")
    assert SkillModel.load(d2).encoder.to_arrays().keys() == loaded.encoder.to_arrays().keys()


def test_a_model_without_encoder_npz_still_loads_with_torch(tmp_path):
    d, imgs = _model_dir(tmp_path)
    (d / "encoder.npz").unlink()
    m = json.loads((d / MANIFEST).read_text())
    del m["sha256"]["encoder.npz"]
    (d / MANIFEST).write_text(json.dumps(m))
    loaded = SkillModel.load(d)
    assert isinstance(loaded.encoder, MaeEncoder)
    assert loaded.predict_one(imgs[0]).w.shape == (1, 10)


def test_a_corrupt_encoder_npz_is_refused_by_name(tmp_path):
    d, _ = _model_dir(tmp_path)
    arrays = dict(np.load(d / "encoder.npz"))
    arrays["be"] = arrays["be"][:-1]
    np.savez(d / "encoder.npz", **arrays)
    m = json.loads((d / MANIFEST).read_text())
    m["sha256"]["encoder.npz"] = sha256_file(d / "encoder.npz")
    (d / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(ModelLoadError, match=r"encoder\.npz.*'be'"):
        SkillModel.load(d)


def test_the_shipped_model_loads_for_the_control_loop_without_torch():
    code = ("import sys, numpy as np\n"
            "from drake_us.resources import default_model_dir\n"
            "from drake_us.skills.model import SkillModel\n"
            "m = SkillModel.load(default_model_dir(), mc=False)\n"
            "p = m.predict_one(np.full((224, 224), 80, np.uint8))\n"
            "assert np.isfinite(p.w).all()\n"
            "print(sorted(k for k in ('torch', 'sklearn', 'scipy.special') if k in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_chi2_quantile_matches_scipy():
    from scipy.stats import chi2

    for k in (1, 2, 3, 10, 40, 50, 60, 200):
        for m in (0.5, 1.0, 2.0, 3.0, 4.0):
            p = math.erf(m / math.sqrt(2.0))
            assert chi2_quantile(p, k) == pytest.approx(chi2.ppf(p, k), rel=1e-9)
    assert chi2_quantile(1e-6, 5) == pytest.approx(chi2.ppf(1e-6, 5), rel=1e-8)
    with pytest.raises(ValueError, match="0 < p < 1"):
        chi2_quantile(1.0, 3)
