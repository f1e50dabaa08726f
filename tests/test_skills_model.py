"""The model directory: round trip, and refusal of tampered, unsafe or incompatible files."""

import json
import shutil

import numpy as np
import pytest
import torch

from drake_us.skills.inference import NumpyMaeEncoder
from drake_us.skills.mae import MaeConfig, MaeEncoder, MaskedAutoencoder
from drake_us.skills.mc import McBaseline
from drake_us.skills.model import MANIFEST, ModelLoadError, SkillModel, sha256_file
from drake_us.skills.patches import select_fixed_indices
from drake_us.skills.policy import GmmSkillPolicy
from drake_us.skills.synthetic import make_demo_data

TINY = MaeConfig(embed_dim=16, depth=1, num_heads=2, decoder_dim=16, decoder_depth=1,
                 decoder_heads=2)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    images, W, _ = make_demo_data(200, seed=2, episodes=2)
    torch.manual_seed(0)
    # as the training pipeline does: the numpy encoder (with the torch module inside)
    enc = NumpyMaeEncoder.from_encoder(
        MaeEncoder(MaskedAutoencoder(TINY), select_fixed_indices(images)))
    V = enc.features(images)
    pol = GmmSkillPolicy(n_components=3, n_init=1).fit(V, W)
    mc = McBaseline(hidden=(32,), epochs=2, batch_size=64).fit(V, W)
    model = SkillModel(enc, pol, mc, metadata={"split": "intra-patient", "seed": 0})
    d = tmp_path_factory.mktemp("model") / "m"
    model.save(d)
    return d, model, images


def _copy(model_dir, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(model_dir, d)
    return d


def _drop_numpy_encoder(d):
    """Remove encoder.npz (a directory written before it): load then reads encoder.pt."""
    (d / "encoder.npz").unlink()
    m = json.loads((d / MANIFEST).read_text())
    del m["sha256"]["encoder.npz"]
    (d / MANIFEST).write_text(json.dumps(m))


def _rehash(d):
    """Make the manifest agree with the (modified) files: a consistent but bad directory."""
    m = json.loads((d / MANIFEST).read_text())
    m["sha256"] = {n: sha256_file(d / n) for n in m["sha256"]}
    (d / MANIFEST).write_text(json.dumps(m))


def test_round_trip_gives_identical_predictions(model_dir):
    d, model, images = model_dir
    assert {p.name for p in d.iterdir()} == {"config.json", "encoder.pt", "encoder.npz",
                                             "policy.npz", "mc.npz", "metadata.json", MANIFEST}
    loaded = SkillModel.load(d)
    a, b = model.predict(images[:20]), loaded.predict(images[:20])
    np.testing.assert_array_equal(a.w, b.w)
    np.testing.assert_array_equal(a.stable, b.stable)
    one = loaded.predict_one(images[3])
    np.testing.assert_allclose(one.w[0], b.w[3], rtol=1e-4, atol=1e-6)  # float32 encoder
    wa, _ = model.predict_mc(images[:5], 50, rng=np.random.default_rng(0))
    wb, _ = loaded.predict_mc(images[:5], 50, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(wa, wb)
    np.testing.assert_array_equal(loaded.encoder.fixed_indices, model.encoder.fixed_indices)
    meta = loaded.metadata
    assert meta["split"] == "intra-patient" and "drake_us_version" in meta


def test_changed_byte_is_detected(model_dir, tmp_path):
    d = _copy(model_dir[0], tmp_path)
    raw = bytearray((d / "policy.npz").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (d / "policy.npz").write_bytes(bytes(raw))
    with pytest.raises(ModelLoadError, match=r"policy\.npz: SHA-256 does not match"):
        SkillModel.load(d)


@pytest.mark.parametrize("what", ["missing_file", "no_manifest", "extra_listed", "unlisted_mc"])
def test_incomplete_directories_are_refused(model_dir, tmp_path, what):
    d = _copy(model_dir[0], tmp_path)
    if what == "missing_file":
        (d / "encoder.pt").unlink()
        match = "missing"
    elif what == "no_manifest":
        (d / MANIFEST).unlink()
        match = "manifest.json: missing"
    elif what == "extra_listed":
        (d / "run.py").write_text("print('hi')")
        m = json.loads((d / MANIFEST).read_text())
        m["sha256"]["run.py"] = sha256_file(d / "run.py")
        (d / MANIFEST).write_text(json.dumps(m))
        match = "unexpected file"
    else:
        m = json.loads((d / MANIFEST).read_text())
        del m["sha256"]["mc.npz"]
        (d / MANIFEST).write_text(json.dumps(m))
        match = "not in the manifest"
    with pytest.raises(ModelLoadError, match=match):
        SkillModel.load(d)


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("touch /tmp/drake_us_pwned_by_test",))


def test_pickled_code_in_weights_is_refused_without_running(model_dir, tmp_path):
    import os

    marker = "/tmp/drake_us_pwned_by_test"
    if os.path.exists(marker):
        os.unlink(marker)
    d = _copy(model_dir[0], tmp_path)
    state = torch.load(d / "encoder.pt", weights_only=True)
    state["evil"] = _Evil()
    torch.save(state, d / "encoder.pt")
    _rehash(d)
    # With encoder.npz, encoder.pt is read when the torch module is asked for: refused then.
    loaded = SkillModel.load(d)
    with pytest.raises(ModelLoadError, match="weights-only"):
        _ = loaded.encoder.model
    _drop_numpy_encoder(d)  # without it, at load
    with pytest.raises(ModelLoadError, match="weights-only"):
        SkillModel.load(d)
    assert not os.path.exists(marker)


def test_object_array_in_npz_is_refused(model_dir, tmp_path):
    d = _copy(model_dir[0], tmp_path)
    with np.load(d / "policy.npz") as z:
        arrays = dict(z)
    arrays["weights"] = np.array([{"a": 1}], dtype=object)
    with open(d / "policy.npz", "wb") as f:
        np.savez(f, **arrays)
    _rehash(d)
    with pytest.raises(ModelLoadError, match="pickle"):
        SkillModel.load(d)


@pytest.mark.parametrize("what", ["shape", "nan_weight", "nan_cov", "not_pd", "indices",
                                  "version", "feature_dim", "mae_config", "json"])
def test_inconsistent_contents_are_refused(model_dir, tmp_path, what):
    d = _copy(model_dir[0], tmp_path)
    if what in ("shape", "nan_weight", "indices"):
        state = torch.load(d / "encoder.pt", weights_only=True)
        if what == "shape":
            state["patch_embed.weight"] = state["patch_embed.weight"][:, :100]
        elif what == "nan_weight":
            state["blocks.0.fc1.bias"][0] = float("nan")
        else:
            state["fixed_patch_indices"] = torch.arange(40, 80)
        torch.save(state, d / "encoder.pt")
        _drop_numpy_encoder(d)  # encoder.pt is then what load reads (encoder.npz: its own test)
        match = {"shape": "patch_embed.weight", "nan_weight": "NaN",
                 "indices": "0..63"}[what]
    elif what in ("nan_cov", "not_pd"):
        with np.load(d / "policy.npz") as z:
            arrays = dict(z)
        if what == "nan_cov":
            arrays["covariances"][1, 2, 2] = np.nan
            match = "NaN"
        else:
            arrays["covariances"][0] = -np.eye(arrays["covariances"].shape[1])
            match = "positive definite"
        np.savez(d / "policy.npz", **arrays)
    else:
        cfg = json.loads((d / "config.json").read_text())
        if what == "version":
            cfg["format_version"] = 99
            match = "format_version 99"
        elif what == "feature_dim":
            cfg["feature_dim"] = 41
            match = "feature_dim"
        elif what == "mae_config":
            cfg["mae"]["embed_dim"] = 32
            match = "do not match|expected"
        else:
            (d / "config.json").write_text("{not json")
            cfg = None
            match = "not valid JSON"
        if cfg is not None:
            (d / "config.json").write_text(json.dumps(cfg))
    _rehash(d)
    with pytest.raises(ModelLoadError, match=match):
        SkillModel.load(d)


def test_not_a_directory(tmp_path):
    with pytest.raises(ModelLoadError, match="does not exist"):
        SkillModel.load(tmp_path / "nope")



def test_state_conditioned_model_round_trip(tmp_path):
    from drake_us.skills.policy import make_transitions

    images, W, ep = make_demo_data(120, seed=4, episodes=2)
    cfg = MaeConfig(**{**TINY.to_dict(), "feature": "decoder_embed"})
    torch.manual_seed(1)
    enc = MaeEncoder(MaskedAutoencoder(cfg), select_fixed_indices(images))
    V = enc.features(images)
    # The fast batch-of-one path agrees with the module in this feature mode too.
    np.testing.assert_allclose(enc.feature_one(images[7]), V[7], rtol=1e-4, atol=1e-5)
    Vt, Wt, Wn = make_transitions(V, W, ep)
    pol = GmmSkillPolicy(n_components=2, n_init=1, condition_on_state=True).fit(Vt, Wt, Wn)
    SkillModel(enc, pol).save(tmp_path / "m")
    loaded = SkillModel.load(tmp_path / "m")
    assert loaded.mc is None and loaded.policy.condition_on_state
    p = loaded.predict_one(images[7], w_prev=W[6])
    q = pol.predict(V[7:8], W[6:7])
    np.testing.assert_allclose(p.w, q.w, rtol=1e-4, atol=1e-6)
    with pytest.raises(Exception, match="no MC baseline"):
        loaded.predict_mc(images[:1])


def test_load_can_set_thread_counts(model_dir):
    from threadpoolctl import threadpool_info, threadpool_limits

    before = torch.get_num_threads()
    with threadpool_limits(limits=None):  # restores BLAS threads on exit
        try:
            m = SkillModel.load(model_dir[0], num_threads=1)
            assert all(i["num_threads"] == 1 for i in threadpool_info()
                       if i["user_api"] == "blas")
            assert m.encoder.torch_encoder is not None  # torch's threads: when torch loads
            assert torch.get_num_threads() == 1
        finally:
            torch.set_num_threads(before)
