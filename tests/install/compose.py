"""A project of someone else's composing drake_us into its own Drake diagram (run by
tests/test_install.py from an unrelated directory, against the installed wheel).

1. Our station in their diagram, with their own Meshcat (localhost), our skill and controller
   systems added with ``AddSkillScanController(..., scenario=...)``: a short closed loop.
2. Only our controller system on their own plant description: their MultibodyPlant with our
   arm parsed through our package map (``package://drake_us/...``), our ``ScanController``
   ticking on it.
"""

import sys

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_us.arm import IIWA_URL, PROBE_HOLDER_URL, make_parser, solve_pose_ik
from drake_us.station import MakeScanStation, load_scenario, seed_station_context
from drake_us.systems import AddSkillScanController, ScanController


def station_composition(seconds: float) -> str:
    scenario = load_scenario("ci", overrides=["controller.supervisor.scan_duration=1.0"])
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, meshcat))
    systems = AddSkillScanController(builder, station, scenario=scenario, prefix="ours_")
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    seed_station_context(diagram, ctx, scenario.random_seed)
    sim.AdvanceTo(seconds)
    phase = systems.controller.phase(systems.controller.GetMyContextFromRoot(ctx))
    fz = station.GetOutputPort("ft.wrench_T").Eval(station.GetMyContextFromRoot(ctx))[2]
    return f"station: t={ctx.get_time():.1f} s phase={phase.name} fz={fz:.2f} N"


def controller_on_own_plant() -> str:
    plant = MultibodyPlant(0.0)
    parser = make_parser(plant)  # Parser(plant) with our package map
    (arm,) = parser.AddModels(url=IIWA_URL)
    (holder,) = parser.AddModels(url=PROBE_HOLDER_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm))
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_ee", arm),
                     plant.GetFrameByName("probe_holder_base", holder))
    plant.Finalize()
    X_WS = RigidTransform(RotationMatrix(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])),
                          [0.6, 0.0, 0.15])
    q0, ok = solve_pose_ik(plant, X_WS.multiply(RigidTransform([0, 0, -0.01])))
    assert ok, "IK of the start pose failed"
    builder = DiagramBuilder()
    ctl = builder.AddSystem(ScanController(plant, X_WS, q0))
    for name, value in (("position_measured", q0), ("velocity_estimated", np.zeros(7)),
                        ("wrench_T", np.zeros(6)), ("q_SP_target", [1.0, 0, 0, 0]),
                        ("fz_target", [5.0]), ("target_stamp_s", [0.0])):
        src = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(src.get_output_port(), ctl.GetInputPort(name))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.2)
    q_cmd = ctl.GetOutputPort("iiwa_position").Eval(ctl.GetMyContextFromRoot(sim.get_context()))
    assert np.all(np.isfinite(q_cmd))
    # approaching: the probe is commanded further along its axis, into the (absent) patient
    return f"controller: phase={ctl.phase(ctl.GetMyContextFromRoot(sim.get_context())).name} " \
           f"|dq|={np.linalg.norm(q_cmd - q0):.2e} rad"


if __name__ == "__main__":
    print(station_composition(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0))
    print(controller_on_own_plant())
    print("composition ok")
