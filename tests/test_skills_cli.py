"""``drake-us train`` end to end on a small generated HDF5 data set."""

import json

import numpy as np
import pytest

from drake_us.cli import main
from drake_us.demos.dataset import Demo, file_sha256, write_dataset
from drake_us.skills.model import SkillModel
from drake_us.skills.synthetic import images_from_latent, latent_walk, w_from_latent


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    rng = np.random.default_rng(0)
    demos = []
    for v in (1, 2):
        for d in range(1, 6):
            z, _ = latent_walk(24, rng)
            w = w_from_latent(z)
            demos.append(Demo(volunteer=v, demo=d, images=images_from_latent(z, rng),
                              quat=w[:, :4], wrench=w[:, 4:], time=np.arange(24) / 10.0))
    path = tmp_path_factory.mktemp("data") / "small.h5"
    write_dataset(path, demos)
    return path


ARGS = ["--epochs", "1", "--batch-size", "16", "--width", "16", "--depth", "1",
        "--decoder-width", "16", "--heads", "2", "--components", "2", "--n-init", "1",
        "--bic-ks", "1,2", "--mc-epochs", "2", "--no-progress"]


def test_train_writes_a_loadable_model(data_file, tmp_path, capsys):
    out = tmp_path / "model"
    rc = main(["train", "--data", str(data_file), "--split", "intra-patient", "--out", str(out),
               *ARGS])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 2 * 4 * 24  # demos 1-4 of both volunteers
    model = SkillModel.load(out)
    meta = model.metadata
    assert meta["dataset_sha256"] == file_sha256(data_file)
    assert meta["split"] == "intra-patient" and meta["seed"] == 0
    assert sorted(map(tuple, meta["train_demos"])) == [(v, d) for v in (1, 2)
                                                       for d in (1, 2, 3, 4)]
    assert set(meta["training"]["bic_scan"]["bic"]) == {"1", "2"}
    assert not (out / "checkpoints").exists()
    img = np.zeros((224, 224), np.uint8)
    p = model.predict_one(img)
    assert p.w.shape == (1, 10) and np.isfinite(p.w).all()
    w, _ = model.predict_mc(img[None], 50)
    assert w.shape == (1, 10)
    # A second run into the same directory needs --overwrite.
    rc = main(["train", "--data", str(data_file), "--out", str(out), *ARGS])
    assert rc == 2
    assert "--overwrite" in capsys.readouterr().err


def test_train_reports_user_errors(data_file, tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "none.h5"), "--out", str(tmp_path / "m")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["train", "--data", str(data_file), "--split", "inter-planet",
                 "--out", str(tmp_path / "m"), *ARGS]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert main(["train", "--data", str(data_file), "--split", "inter-patient",
                 "--out", str(tmp_path / "m"), *ARGS[:-1], "--width", "30"]) == 2
    assert "divisible" in capsys.readouterr().err


def test_train_relative_target_on_a_reused_encoder(data_file, tmp_path, capsys):
    """--encoder-from reuses a model's encoder (the same weights), --target relative --horizon
    records the target kind; the MAE flags and a horizon on an absolute target are refused."""
    first = tmp_path / "first"
    assert main(["train", "--data", str(data_file), "--out", str(first), *ARGS]) == 0
    capsys.readouterr()
    out = tmp_path / "rel"
    rc = main(["train", "--data", str(data_file), "--out", str(out), "--encoder-from",
               str(first), "--target", "relative", "--horizon", "0.5", "--components", "2",
               "--n-init", "1", "--bic-ks", "", "--no-mc", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["target"] == "relative" and summary["horizon_s"] == 0.5
    assert summary["frames"] == 2 * 4 * 24
    model, base = SkillModel.load(out), SkillModel.load(first)
    assert (model.target, model.horizon_s) == ("relative", 0.5)
    assert model.metadata["training"]["n_nodes_relative"] == 2 * 4 * (24 - 5)
    img = np.full((224, 224), 60, np.uint8)
    np.testing.assert_allclose(model.features(img[None]), base.features(img[None]))
    for extra, needle in ((["--encoder-from", str(first), "--epochs", "1"], "--epochs"),
                          (["--horizon", "1.0"], "--target relative only"),
                          (["--target", "relative", "--horizon", "0"], "horizon_s")):
        rc = main(["train", "--data", str(data_file), "--out", str(tmp_path / "bad"), *extra])
        assert rc == 2
        assert needle in capsys.readouterr().err
