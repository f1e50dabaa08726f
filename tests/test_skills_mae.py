"""Patch grid, masking, the MAE's 40-D feature, seeded and resumable training."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from sklearn.linear_model import Ridge

from drake_us.skills.mae import MaeConfig, MaeConfigError, MaeEncoder, MaskedAutoencoder
from drake_us.skills.patches import (
    PatchError,
    check_fixed_indices,
    check_images,
    gather_patches,
    patchify,
    random_keep_indices,
    select_fixed_indices,
    unpatchify,
)
from drake_us.skills.synthetic import make_demo_data, sector_mask
from drake_us.skills.training import (
    CHECKPOINT_NAME,
    MaeTrainConfig,
    TrainingError,
    load_checkpoint,
    train_mae,
)

TINY = MaeConfig(embed_dim=32, depth=1, num_heads=2, decoder_dim=32, decoder_depth=1,
                 decoder_heads=2)


@pytest.fixture(scope="module")
def data():
    return make_demo_data(360, seed=3, episodes=4)


@pytest.fixture(scope="module")
def trained(data):
    images = data[0]
    model, hist = train_mae(images[:300], TINY, MaeTrainConfig(epochs=3, batch_size=32, seed=0),
                            progress=False)
    return model, hist


def test_patchify_round_trip_and_layout():
    x = torch.arange(2 * 224 * 224, dtype=torch.int64).reshape(2, 224, 224)
    p = patchify(x)
    assert p.shape == (2, 64, 784)
    assert torch.equal(unpatchify(p), x)
    # Patch 8*r + c is the 28x28 block at grid row r, column c, row-major inside.
    r, c = 5, 2
    assert torch.equal(p[1, 8 * r + c], x[1, 28 * r:28 * r + 28, 28 * c:28 * c + 28].reshape(-1))
    with pytest.raises(PatchError):
        patchify(torch.zeros(1, 224, 223))


def test_random_masks_split_the_grid():
    g = torch.Generator().manual_seed(0)
    keep, masked = random_keep_indices(16, g)
    assert keep.shape == (16, 40) and masked.shape == (16, 24)
    for k, m in zip(keep, masked):
        assert sorted(set(k.tolist()) | set(m.tolist())) == list(range(64))
        assert torch.all(k[1:] > k[:-1]) and torch.all(m[1:] > m[:-1])
    assert len({tuple(k.tolist()) for k in keep}) == 16  # a different set per image
    k2, _ = random_keep_indices(16, torch.Generator().manual_seed(0))
    assert torch.equal(keep, k2)


def test_fixed_indices_validation_and_selection(data):
    images = data[0]
    idx = select_fixed_indices(images)
    check_fixed_indices(idx)
    mask = torch.from_numpy(sector_mask()).float()
    in_sector = patchify(mask[None])[0].mean(1).numpy()
    # Patches entirely outside the sector are never chosen.
    assert np.all(in_sector[idx] > 0)
    assert set(np.nonzero(in_sector == 0)[0]).isdisjoint(idx)
    r = select_fixed_indices(images, method="random", seed=4)
    assert np.array_equal(r, select_fixed_indices(images, method="random", seed=4))
    for bad in (np.arange(39), np.arange(40)[::-1], np.arange(25, 65), np.zeros(40, int),
                np.arange(40.0)):
        with pytest.raises(PatchError):
            check_fixed_indices(bad)
    with pytest.raises(PatchError, match="uint8"):
        check_images(images.astype(np.float32))


def test_config_validation():
    with pytest.raises(MaeConfigError, match="divisible"):
        MaeConfig(embed_dim=30, num_heads=4)
    with pytest.raises(MaeConfigError, match="feature"):
        MaeConfig(feature="postnorm_sum")
    with pytest.raises(MaeConfigError, match="unknown"):
        MaeConfig.from_dict({"width": 3})
    assert MaeConfig.from_dict(TINY.to_dict()) == TINY


def test_training_reduces_loss(trained):
    _, hist = trained
    assert len(hist) == 3 and all(np.isfinite(hist))
    assert hist[-1] < hist[0]


def test_feature_is_informative(data, trained):
    images, W, _ = data
    model, _ = trained
    enc = MaeEncoder(model, select_fixed_indices(images[:300]))
    V = enc.features(images)
    assert V.shape == (360, 40)
    std = V.std(0)
    assert np.all(std > 1e-3 * np.abs(V).mean())  # every dimension varies across images
    probe = Ridge(alpha=1.0).fit(V[:300], W[:300])
    pred = probe.predict(V[300:])
    mse = ((pred - W[300:]) ** 2).mean(0)
    base = ((W[300:] - W[:300].mean(0)) ** 2).mean(0)
    assert mse[6] < 0.6 * base[6]  # fz: compression moves the organ
    assert mse[1] < 0.6 * base[1]  # qx: the tilt moves it sideways
    # The degenerate alternative (DESIGN point 1): after the final norm (without its affine
    # part) each token's channels sum to zero whatever the image.
    with torch.inference_mode():
        tok = model.encode(enc._kept_patches(images[:20]), enc._idx_t)
        post = torch.nn.functional.layer_norm(tok, tok.shape[-1:]).sum(-1)
    assert float(post.abs().max()) < 1e-4 < float(torch.from_numpy(V[:20]).std(0).min())


def test_feature_uses_only_the_fixed_patches(data, trained):
    images = data[0]
    model, _ = trained
    idx = select_fixed_indices(images[:300])
    enc = MaeEncoder(model, idx)
    img = images[0].copy()
    f0 = enc.feature_one(img)
    outside = sorted(set(range(64)) - set(idx.tolist()))[0]
    r, c = divmod(outside, 8)
    img2 = img.copy()
    img2[28 * r:28 * r + 28, 28 * c:28 * c + 28] = 200
    np.testing.assert_array_equal(enc.feature_one(img2), f0)
    r, c = divmod(int(idx[10]), 8)
    img3 = img.copy()
    img3[28 * r:28 * r + 28, 28 * c:28 * c + 28] = 200
    assert not np.allclose(enc.feature_one(img3), f0)
    np.testing.assert_allclose(enc.features(images[:1])[0], f0, rtol=1e-6)


def test_decoder_embed_feature_mode(data):
    images = data[0]
    cfg = MaeConfig(**{**TINY.to_dict(), "feature": "decoder_embed"})
    torch.manual_seed(0)
    enc = MaeEncoder(MaskedAutoencoder(cfg), select_fixed_indices(images))
    V = enc.features(images[:50])
    assert V.shape == (50, 40) and np.all(V.std(0) > 0)


def _state(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_training_is_deterministic_under_a_seed(data):
    images = data[0][:96]
    tc = MaeTrainConfig(epochs=1, batch_size=32, seed=5)
    a, ha = train_mae(images, TINY, tc, progress=False)
    b, hb = train_mae(images, TINY, tc, progress=False)
    c, _ = train_mae(images, TINY, MaeTrainConfig(epochs=1, batch_size=32, seed=6),
                     progress=False)
    sa, sb, sc = _state(a), _state(b), _state(c)
    assert ha == hb
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_resume_continues_exactly(tmp_path, data):
    images = data[0][:96]
    full, hf = train_mae(images, TINY, MaeTrainConfig(epochs=2, batch_size=32, seed=1),
                         checkpoint_dir=tmp_path / "a", progress=False)
    train_mae(images, TINY, MaeTrainConfig(epochs=1, batch_size=32, seed=1),
              checkpoint_dir=tmp_path / "b", progress=False)
    ck = load_checkpoint(tmp_path / "b" / CHECKPOINT_NAME)
    assert int(ck["epoch"]) == 1
    resumed, hr = train_mae(images, TINY, MaeTrainConfig(epochs=2, batch_size=32, seed=1),
                            checkpoint_dir=tmp_path / "b", progress=False)
    assert hr == pytest.approx(hf, rel=1e-12)
    s1, s2 = _state(full), _state(resumed)
    assert all(torch.allclose(s1[k], s2[k], rtol=0, atol=1e-7) for k in s1)
    # A checkpoint of another configuration is refused, not silently mixed in.
    other = MaeConfig(**{**TINY.to_dict(), "embed_dim": 16})
    with pytest.raises(TrainingError, match="another directory"):
        train_mae(images, other, MaeTrainConfig(epochs=2, batch_size=32, seed=1),
                  checkpoint_dir=tmp_path / "b", progress=False)
    # A corrupted checkpoint is a clear error.
    (tmp_path / "b" / CHECKPOINT_NAME).write_bytes(b"not a checkpoint")
    with pytest.raises(TrainingError, match="weights-only"):
        train_mae(images, TINY, MaeTrainConfig(epochs=2, batch_size=32, seed=1),
                  checkpoint_dir=tmp_path / "b", progress=False)


def test_loss_is_the_masked_patch_error_of_the_reconstruction(data):
    torch.manual_seed(0)
    model = MaskedAutoencoder(TINY).eval()
    imgs = torch.from_numpy(data[0][:4])
    with torch.no_grad():
        loss = model.loss(imgs, torch.Generator().manual_seed(3))
    keep, masked = random_keep_indices(4, torch.Generator().manual_seed(3))
    x = patchify(imgs.float() / 255.0)
    with torch.no_grad():
        rec = model.reconstruct(model.encode(gather_patches(x, keep), keep), keep)
    assert rec.shape == (4, 64, 784)
    t = gather_patches(x, masked)
    t = (t - t.mean(-1, keepdim=True)) / torch.sqrt(t.var(-1, keepdim=True, unbiased=False) + 1e-6)
    ref = ((gather_patches(rec, masked) - t) ** 2).mean()
    assert float(loss) == pytest.approx(float(ref), rel=1e-5)


def _probe_r2(V, W, n_train, cols=(1, 6)):
    probe = Ridge(alpha=1.0).fit(V[:n_train], W[:n_train])
    pred = probe.predict(V[n_train:])
    mse = ((pred - W[n_train:]) ** 2).mean(0)
    base = ((W[n_train:] - W[:n_train].mean(0)) ** 2).mean(0)
    return 1.0 - mse[list(cols)] / base[list(cols)]


@pytest.mark.parametrize("mask", ["random", "fixed"])
def test_auxiliary_head_makes_the_readout_feature_carry_w(data, mask):
    images, W, _ = data
    fixed = select_fixed_indices(images[:300])
    wc = (W - W[:300].mean(0)) / np.where(W[:300].std(0) > 1e-9, W[:300].std(0), 1.0)
    tc = MaeTrainConfig(epochs=4, batch_size=32, seed=0)
    r2 = {}
    for aux in (0.0, 1.0):
        cfg = MaeConfig(**{**TINY.to_dict(), "feature": "readout", "aux_weight": aux,
                           "train_mask": mask, "augment": 0.1})
        model, hist = train_mae(images[:300], cfg, tc, progress=False, targets=wc[:300],
                                fixed_indices=fixed)
        assert all(np.isfinite(hist))
        enc = MaeEncoder(model, fixed)
        V = enc.features(images)
        # The fast path computes the same readout as the module.
        np.testing.assert_allclose(enc.feature_one(images[5]), V[5], rtol=1e-4, atol=1e-4)
        r2[aux] = _probe_r2(V, W, 300)
    assert hasattr(model, "aux_head")
    assert np.all(r2[1.0] > 0.8), r2  # the head's linear target is in the feature (qx, fz)
    assert r2[1.0].mean() > r2[0.0].mean(), r2


def test_auxiliary_training_needs_targets_and_fixed_indices(data):
    images = data[0][:64]
    cfg = MaeConfig(**{**TINY.to_dict(), "feature": "readout", "aux_weight": 1.0})
    tc = MaeTrainConfig(epochs=1, batch_size=32)
    with pytest.raises(TrainingError, match="fixed_indices"):
        train_mae(images, cfg, tc, progress=False, targets=np.zeros((64, 10)))
    with pytest.raises(TrainingError, match="targets"):
        train_mae(images, cfg, tc, progress=False, fixed_indices=np.arange(40))
    with pytest.raises(TrainingError, match="targets must be"):
        train_mae(images, cfg, tc, progress=False, targets=np.zeros((63, 10)),
                  fixed_indices=np.arange(40))


def test_postnorm_feature_is_the_degenerate_literal_reading(data):
    images = data[0]
    cfg = MaeConfig(**{**TINY.to_dict(), "feature": "postnorm"})
    torch.manual_seed(0)
    enc = MaeEncoder(MaskedAutoencoder(cfg), select_fixed_indices(images))
    V = enc.features(images[:50])
    # LayerNorm with its initial affine part (ones, zeros): every token sums to ~0.
    assert float(np.abs(V).max()) < 1e-3
    np.testing.assert_allclose(enc.feature_one(images[3]), V[3], atol=1e-4)


def test_new_config_fields_are_validated():
    for bad in ({"train_mask": "sometimes"}, {"aux_weight": -1.0}, {"augment": 2.0},
                {"feature": "sum"}, {"aux_pose_weight": 0.0}, {"aux_pose_weight": True}):
        with pytest.raises(MaeConfigError):
            MaeConfig(**{**TINY.to_dict(), **bad})


def test_aux_pose_weight_weighs_the_quaternion_against_the_wrench():
    fixed = torch.arange(40)
    imgs = torch.randint(0, 256, (3, 224, 224), generator=torch.Generator().manual_seed(0))
    tgt = torch.randn(3, 10, generator=torch.Generator().manual_seed(1))
    losses = {}
    for a in (1.0, 3.0):
        torch.manual_seed(0)
        m = MaskedAutoencoder(MaeConfig(**{**TINY.to_dict(), "feature": "linear",
                                           "aux_weight": 1.0, "train_mask": "fixed",
                                           "aux_pose_weight": a}))
        with torch.no_grad():
            losses[a] = float(m.loss(imgs, torch.Generator().manual_seed(2), tgt, fixed))
            x = patchify(imgs.float() / 255.0)
            err = (m.aux_head(m.features(x[:, fixed], fixed)) - tgt).square()
            m.config = replace(m.config, aux_weight=0.0)  # the reconstruction part alone
            rec = float(m.loss(imgs, torch.Generator().manual_seed(2), tgt, fixed))
        wts = torch.tensor([a] * 4 + [1.0] * 6)
        want = rec + float((err * wts).sum(-1).mean() / wts.sum())
        assert losses[a] == pytest.approx(want, rel=1e-5)
    assert losses[1.0] != pytest.approx(losses[3.0], rel=1e-4)


def test_knn_patch_selection_keeps_the_patches_that_carry_w():
    rng = np.random.default_rng(0)
    n = 600
    images = rng.integers(0, 60, (n, 224, 224)).astype(np.uint8)
    W = rng.normal(size=(n, 10))
    groups = np.repeat(np.arange(6), 100)
    informative = (0, 9, 63)  # patches whose brightness is w's first entry (noise elsewhere)
    for p in informative:
        r, c = divmod(p, 8)
        images[:, r * 28:(r + 1) * 28, c * 28:(c + 1) * 28] = np.clip(
            128 + 40 * W[:, :1, None], 0, 255).astype(np.uint8)
    fixed = select_fixed_indices(images, 40, method="knn", w=W, groups=groups)
    assert fixed.shape == (40,) and np.all(np.diff(fixed) > 0)
    assert set(informative) <= set(fixed.tolist())
    again = select_fixed_indices(images, 40, method="knn", w=W, groups=groups)
    np.testing.assert_array_equal(fixed, again)
    with pytest.raises(PatchError, match="needs w and groups"):
        select_fixed_indices(images, 40, method="knn")
    with pytest.raises(PatchError, match="2 demonstrations"):
        select_fixed_indices(images, 40, method="knn", w=W, groups=np.zeros(n))
    with pytest.raises(PatchError, match="unknown method"):
        select_fixed_indices(images, 40, method="best")
