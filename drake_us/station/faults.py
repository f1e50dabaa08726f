"""Faults that change the simulated patient in the context: tensed muscles (tissue stiffening).

``set_tissue_modulus_scale(station, root_context, scale)`` replaces the torso's proximity
properties in SceneGraph's context (``SceneGraph.AssignRole(context, ..., RoleAssign.kReplace)``)
with the model's hydroelastic modulus times ``scale``; SceneGraph rebuilds the compliant
pressure field from them, so the plant's contact stiffens from the next step on. The model
(and any other context) keeps the relaxed modulus. The ultrasound image's compression law is the
anatomy's and does not stiffen (docs/reliability.md).

A LeafSystem cannot change SceneGraph's context, so the run loop applies it at the times
``drake_us.control.faults.tissue_change_times`` lists (``drake_us.faults.run``).
"""

from __future__ import annotations

import math

from pydrake.geometry import ProximityProperties, RoleAssign

TORSO_BODY = "patient_torso"


def torso_geometry(station):
    """(plant, scene_graph, the torso's collision geometry id) of a simulated station."""
    plant = station.GetSubsystemByName("plant")
    scene_graph = station.GetSubsystemByName("scene_graph")
    ids = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(TORSO_BODY))
    if len(ids) != 1:
        raise ValueError(f"the station's {TORSO_BODY} has {len(ids)} collision geometries, "
                         "expected 1")
    return plant, scene_graph, ids[0]


def model_modulus_pa(station) -> float:
    """The torso's hydroelastic modulus in the station's model (Pa)."""
    _, scene_graph, gid = torso_geometry(station)
    props = scene_graph.model_inspector().GetProximityProperties(gid)
    return float(props.GetProperty("hydroelastic", "hydroelastic_modulus"))


def context_modulus_pa(station, root_context) -> float:
    """The torso's hydroelastic modulus in ``root_context`` (Pa)."""
    _, scene_graph, gid = torso_geometry(station)
    sg_context = scene_graph.GetMyContextFromRoot(root_context)
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    props = inspector.GetProximityProperties(gid)
    return float(props.GetProperty("hydroelastic", "hydroelastic_modulus"))


def set_tissue_modulus_scale(station, root_context, scale: float) -> None:
    """Sets the torso's hydroelastic modulus in ``root_context`` to the model's × ``scale``."""
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"set_tissue_modulus_scale: scale must be positive, got {scale}")
    plant, scene_graph, gid = torso_geometry(station)
    props = ProximityProperties(scene_graph.model_inspector().GetProximityProperties(gid))
    e0 = float(props.GetProperty("hydroelastic", "hydroelastic_modulus"))
    props.UpdateProperty("hydroelastic", "hydroelastic_modulus", e0 * float(scale))
    sg_context = scene_graph.GetMyMutableContextFromRoot(root_context)
    scene_graph.AssignRole(sg_context, plant.get_source_id(), gid, props, RoleAssign.kReplace)
