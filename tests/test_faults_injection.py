"""The fault-injection systems on small inputs: FaultInjector per kind (time-varying sources in,
the corrupted signals out), its splicing into a wired closed loop, PatientMotionSource, and the
tissue stiffening in SceneGraph's context."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.control.faults import FaultConfig, patient_displacement
from drake_us.station import (
    MakeScanStation,
    load_scenario,
    make_arm_plant,
    solve_start_pose,
    start_pose_world,
)
from drake_us.station.faults import context_modulus_pa, model_modulus_pa, set_tissue_modulus_scale
from drake_us.station.patient import default_patient
from drake_us.systems.faults import FaultInjector, PatientMotionSource

N = 7
VECTORS = {"wrench_T": 6, "position_measured": N, "velocity_estimated": N, "probe_pose_S": 7,
           "q_SP_target": 4, "wrench_target": 6, "iiwa_position": N,
           "iiwa_feedforward_torque": N}


class Ramp(LeafSystem):
    """Outputs ``t + k`` on every entry of every vector port (k: the port's number) and an image
    whose pixels are ``round(100 t) mod 256``: live values that change every instant."""

    def __init__(self) -> None:
        super().__init__()
        for k, (name, size) in enumerate(VECTORS.items()):
            self.DeclareVectorOutputPort(
                name, size, lambda c, o, k=k, size=size: o.SetFromVector(
                    np.full(size, c.get_time() + k)))
        self.DeclareAbstractOutputPort(
            "image", lambda: AbstractValue.Make(ImageGrey8U(224, 224)), self._image)

    def _image(self, context, output) -> None:
        img = ImageGrey8U(224, 224)
        img.mutable_data[:] = int(round(100 * context.get_time())) % 256
        output.set_value(img)


def _rig(faults, seed=0):
    b = DiagramBuilder()
    src = b.AddSystem(Ramp())
    inj = b.AddSystem(FaultInjector(faults, N, seed))
    for name in [*VECTORS, "image"]:
        b.Connect(src.GetOutputPort(name), inj.GetInputPort(name))
    sim = Simulator(b.Build())
    sim.Initialize()
    return sim, inj


def _at(sim, inj, t):
    sim.AdvanceTo(t)
    ctx = inj.GetMyContextFromRoot(sim.get_context())
    vec = {name: inj.GetOutputPort(name).Eval(ctx)
           for name in [*VECTORS, "ft_age_s", "image_age_s"]}
    vec["image"] = np.asarray(inj.GetOutputPort("image").Eval(ctx).data)[:, :, 0]
    return vec


def _f(kind, start=0.5, **kw):
    return FaultConfig(kind=kind, start_s=start, **kw)


def test_no_fault_passes_everything_through():
    sim, inj = _rig([])
    out = _at(sim, inj, 0.7)
    for k, name in enumerate(VECTORS):
        np.testing.assert_allclose(out[name], 0.7 + k)
    assert out["ft_age_s"][0] == 0.0 and out["image_age_s"][0] == 0.0
    assert np.all(out["image"] == 70)


def test_ft_silence_holds_the_reading_and_reports_its_age():
    sim, inj = _rig([_f("ft_silence", duration_s=0.3)])
    out = _at(sim, inj, 0.7)
    np.testing.assert_allclose(out["wrench_T"], 0.5)   # held at its start value
    assert out["ft_age_s"][0] == pytest.approx(0.2)
    np.testing.assert_allclose(out["position_measured"], 1.7)  # the rest is live
    out = _at(sim, inj, 0.9)
    np.testing.assert_allclose(out["wrench_T"], 0.9)   # the stream is back
    assert out["ft_age_s"][0] == 0.0


def test_ft_stuck_holds_with_fresh_age_and_spike_adds():
    sim, inj = _rig([_f("ft_stuck"), _f("ft_spike", start=0.6, duration_s=0.05)])
    out = _at(sim, inj, 0.62)
    np.testing.assert_allclose(out["wrench_T"][[0, 1, 3, 4, 5]], 0.5)
    assert out["wrench_T"][2] == pytest.approx(30.5) and out["ft_age_s"][0] == 0.0


def test_image_freeze_stall_black_noise():
    faults = [_f("image_freeze", duration_s=0.2), _f("image_stall", start=1.0),
              _f("image_black", start=2.0), _f("image_noise", start=3.0)]
    sim, inj = _rig(faults, seed=5)
    out = _at(sim, inj, 0.6)
    assert np.all(out["image"] == 50) and out["image_age_s"][0] == 0.0
    out = _at(sim, inj, 1.3)
    assert np.all(out["image"] == 100) and out["image_age_s"][0] == pytest.approx(0.3)
    out = _at(sim, inj, 2.5)
    assert not out["image"].any()
    noisy = _at(sim, inj, 3.5)["image"]
    assert noisy.std() > 50
    sim2, inj2 = _rig(faults, seed=5)
    np.testing.assert_array_equal(_at(sim2, inj2, 3.5)["image"], noisy)  # seeded
    sim3, inj3 = _rig(faults, seed=6)
    assert not np.array_equal(_at(sim3, inj3, 3.5)["image"], noisy)


def test_arm_status_stale_and_lost_commands_hold_their_start_values():
    sim, inj = _rig([_f("arm_status_stale"), _f("arm_command_lost", start=0.6)])
    out = _at(sim, inj, 0.7)
    np.testing.assert_allclose(out["position_measured"], 1.5)
    np.testing.assert_allclose(out["velocity_estimated"], 2.5)
    np.testing.assert_allclose(out["probe_pose_S"], 3.5)
    np.testing.assert_allclose(out["iiwa_position"], 6.6)
    np.testing.assert_allclose(out["iiwa_feedforward_torque"], 7.6)
    np.testing.assert_allclose(out["wrench_T"], 0.7)


def test_policy_faults():
    sim, inj = _rig([_f("policy_nan", duration_s=0.1), _f("policy_ood", start=1.0)])
    out = _at(sim, inj, 0.55)
    assert np.all(np.isnan(out["q_SP_target"])) and np.all(np.isnan(out["wrench_target"]))
    out = _at(sim, inj, 1.2)
    assert out["wrench_target"][2] == 200.0


def test_patient_motion_source_is_breathing_plus_the_faults():
    faults = [_f("patient_jolt", start=1.0), _f("breathing_amplitude", start=2.0)]
    b = DiagramBuilder()
    src = b.AddSystem(PatientMotionSource(0.004, 4.0, faults))
    sim = Simulator(b.Build())
    for t in (0.5, 1.05, 3.3):
        sim.AdvanceTo(t)
        ctx = src.GetMyContextFromRoot(sim.get_context())
        np.testing.assert_allclose(src.get_output_port().Eval(ctx),
                                   patient_displacement(t, 0.004, 4.0, faults))


def test_tissue_stiffening_replaces_the_modulus_in_the_context_only():
    scenario = load_scenario("ci")
    station = MakeScanStation(scenario)
    ctx = station.CreateDefaultContext()
    e0 = model_modulus_pa(station)
    set_tissue_modulus_scale(station, ctx, 3.0)
    assert context_modulus_pa(station, ctx) == pytest.approx(3 * e0)
    assert model_modulus_pa(station) == pytest.approx(e0)
    other = station.CreateDefaultContext()
    assert context_modulus_pa(station, other) == pytest.approx(e0)
    set_tissue_modulus_scale(station, ctx, 1.0)
    assert context_modulus_pa(station, ctx) == pytest.approx(e0)
    with pytest.raises(ValueError, match="scale must be positive"):
        set_tissue_modulus_scale(station, ctx, 0.0)


def test_tissue_stiffening_triples_the_contact_force_of_an_indented_probe():
    """The probe held 4 mm into the torso: one plant step after the modulus is tripled in the
    context, the hydroelastic contact force is three times the relaxed one's."""
    scenario = load_scenario("ci")
    station = MakeScanStation(scenario)
    plant = station.GetSubsystemByName("plant")
    X_WP = start_pose_world(13, default_patient(13)).multiply(RigidTransform([0, 0, 0.004]))
    q, ok = solve_start_pose(make_arm_plant(), X_WP)
    assert ok
    ctx = station.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(ctx),
                       plant.GetModelInstanceByName("iiwa14"), q)
    station.GetInputPort("iiwa.position").FixValue(ctx, q)
    station.GetInputPort("iiwa.feedforward_torque").FixValue(ctx, np.zeros(7))

    def force_after_one_step(context):
        sim = Simulator(station, context)
        sim.AdvanceTo(context.get_time() + scenario.plant_config.time_step)
        results = station.GetOutputPort("plant.contact_results").Eval(context)
        return sum(abs(results.hydroelastic_contact_info(i).F_Ac_W().translational()[2])
                   for i in range(results.num_hydroelastic_contacts()))

    stiff = ctx.Clone()
    set_tissue_modulus_scale(station, stiff, 3.0)
    f1, f3 = force_after_one_step(ctx), force_after_one_step(stiff)
    assert f1 > 1.0
    assert f3 == pytest.approx(3.0 * f1, rel=0.1)
