import json

import pytest

from drake_us.cohort import CohortError
from drake_us.demos.generate import GenerationConfig, code_fingerprint, is_cached


def test_config_json_names_the_code():
    j = json.loads(GenerationConfig().to_json())
    assert j["code"] == code_fingerprint() and len(j["code"]) == 16
    assert j["volunteers"] == list(range(1, 25)) and j["demos"] == 5
    assert GenerationConfig(seed=1).to_json() != GenerationConfig(seed=2).to_json()


@pytest.mark.parametrize("kw,err", [
    ({"volunteers": (0, 1)}, CohortError), ({"volunteers": (1, 1)}, ValueError),
    ({"demos": 0}, ValueError), ({"duration_s": 0.1}, ValueError),
])
def test_bad_config(kw, err):
    with pytest.raises(err):
        GenerationConfig(**kw)


def test_not_cached_when_missing_or_broken(tmp_path):
    assert not is_cached(tmp_path / "none.h5", GenerationConfig())
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"junk")
    assert not is_cached(bad, GenerationConfig())


def test_start_placements_option():
    with pytest.raises(ValueError, match="start_placements 'sideways'"):
        GenerationConfig(start_placements="sideways")
    # the default keeps the stored configuration's key set; random is a different cache entry
    assert "start_placements" not in json.loads(GenerationConfig().to_json())
    j = json.loads(GenerationConfig(start_placements="random").to_json())
    assert j["start_placements"] == "random"


def test_random_placement_demos_start_at_the_drawn_placement(tmp_path):
    """Each demonstration starts at its own drawn placement (orientation within the hand's
    tremor, contact point within its slide), recorded in the demo's attributes; the nominal
    default starts vertical on the site."""
    import numpy as np

    from drake_us.anatomy import make_patient
    from drake_us.demos.dataset import DemoDataset
    from drake_us.demos.generate import demo_placement, generate_dataset
    from drake_us.demos.placements import placement_pose_S
    from drake_us.demos.strategy import Phase, orientation_angles
    from drake_us.geometry import quat_geodesic_deg

    cfg = GenerationConfig(volunteers=(13,), demos=2, duration_s=6.0, align_s=(1.0, 1.0),
                           start_placements="random")
    path, generated = generate_dataset(tmp_path / "p.h5", cfg, workers=1)
    R = make_patient(13).torso_radius_m
    draws = [demo_placement(0, 13, d) for d in (1, 2)]
    assert draws[0] != draws[1] and draws[0] == demo_placement(0, 13, 1)
    with DemoDataset(path) as ds:
        for d, values in zip((1, 2), draws):
            demo = ds.load((13, d), truth=True)
            np.testing.assert_allclose(demo.attrs["placement"], values)
            q, p = placement_pose_S(*values, R)
            truth = demo.truth
            align = truth["phase"] == Phase.ALIGN
            assert align[0] and align.sum() == 10
            # held at the placement through the alignment (tremor < 1.5°, slide < 5 mm)
            assert np.max(quat_geodesic_deg(truth["q_SP"][align], q)) < 1.5
            assert np.max(np.linalg.norm(truth["p_SP"][align] - p, axis=1)) < 0.005
            # the recorded IMU orientation is in S, as the benchmark's
            assert quat_geodesic_deg(demo.quat[0], q) < 3.0
            # the examination starts from the placement's angles
            yaw, fan, _ = orientation_angles(truth["q_SP"][int(align.sum())])
            yaw0, fan0, _ = orientation_angles(q)
            assert abs(yaw - yaw0) < np.radians(3.0)
    nominal = GenerationConfig(volunteers=(13,), demos=1, duration_s=3.0, align_s=(1.0, 1.0))
    path, _ = generate_dataset(tmp_path / "n.h5", nominal, workers=1)
    with DemoDataset(path) as ds:
        demo = ds.load((13, 1), truth=True)
        assert "placement" not in demo.attrs
        assert np.max(quat_geodesic_deg(demo.truth["q_SP"][:10], [1, 0, 0, 0])) < 4.0
        assert np.max(np.abs(demo.truth["p_SP"][:10])) < 0.005
