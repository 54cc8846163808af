"""The simulated bin-picking station, built as pure functions of a :class:`Scenario`.

Two layers, kept apart on purpose:

* **Scene** (:func:`add_scene`, :func:`add_cameras`, :func:`settle_object`): the
  ``MultibodyPlant`` + ``SceneGraph`` with the iiwa 7 (base welded at the world origin), the
  WSG 50 welded to link 7, two bins and one YCB object, plus a VTK renderer and an
  ``RgbdSensor`` per camera. A later issue renders a synthetic dataset with these alone.
* **Station** (:func:`build_station`): the scene plus the controllers an episode needs:
  an ``InverseDynamicsController`` that makes the iiwa follow a joint trajectory from a
  ``TrajectorySource`` (replaced once a plan exists) and a ``SchunkWsgPositionController``
  fed by a second trajectory source for the finger opening; optionally a Meshcat visualizer.

The object's random drop is simulated separately (:func:`settle_object`, bins + object only,
cheap) so that the station starts with the object at rest; it is reproducible from the
scenario's seed.

pydrake is imported inside the functions (the module imports without it).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from fvitgrasp.sim.models import (
    BIN_URL,
    IIWA7_URL,
    WSG_URL,
    WSG_WELDED_URL,
    get_object,
    make_parser,
)
from fvitgrasp.sim.scenario import CameraSpec, Scenario

# Pose of the WSG "body" frame G in iiwa link 7's frame: fingers (+y_G) along link 7's z axis
# (out of the flange), 9 cm out from the link frame, as in Drake's manipulation station.
X_7G_RPY = (np.pi / 2, 0.0, np.pi / 2)
X_7G_XYZ = (0.0, 0.0, 0.09)

IIWA_KP = 100.0
IIWA_KI = 1.0
IIWA_KD = 20.0


def rigid_transform(X: np.ndarray):
    """A 4x4 numpy pose as a pydrake ``RigidTransform``."""
    from pydrake.math import RigidTransform

    return RigidTransform(np.asarray(X, dtype=float))


def X_7G():
    """RigidTransform of the gripper frame G in iiwa link 7."""
    from pydrake.math import RigidTransform, RollPitchYaw

    return RigidTransform(RollPitchYaw(*X_7G_RPY), np.array(X_7G_XYZ))


@dataclass
class SceneHandles:
    """What :func:`add_scene` added: the plant, scene graph and model instances."""

    plant: object
    scene_graph: object
    iiwa: object | None
    wsg: object | None
    bins: dict
    object_instance: object
    object_body: object


def _plant_config(scenario: Scenario):
    from pydrake.multibody.plant import MultibodyPlantConfig

    return MultibodyPlantConfig(
        time_step=scenario.time_step,
        contact_model=scenario.contact_model,
        discrete_contact_approximation=scenario.discrete_contact_approximation,
    )


def add_scene(builder, scenario: Scenario, *, X_WO: np.ndarray | None = None,
              with_robot: bool = True, with_object: bool = True, with_environment: bool = True,
              ground_rgba=None) -> SceneHandles:
    """Add plant + scene graph with robot, gripper, bins and the object to ``builder``.

    The plant is finalized. The object is a free body whose *default* pose is ``X_WO``
    (4x4, pose of its body frame in world) when given, so every new context starts there.
    ``with_robot=False`` leaves out the iiwa and the WSG (used for the cheap settling drop);
    ``with_object=False`` leaves out the object (the motion planner's collision scene);
    ``with_environment=False`` leaves out the floor and the bins (with ``with_object=False``:
    the robot alone, whose own links the planner keeps apart).
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant

    plant, scene_graph = AddMultibodyPlant(_plant_config(scenario), builder)
    obj = get_object(scenario.object)
    parser = make_parser(plant, scenario.object)
    world = plant.world_frame()

    iiwa = wsg = None
    if with_robot:
        (iiwa,) = parser.AddModels(url=IIWA7_URL)
        plant.WeldFrames(world, plant.GetFrameByName("iiwa_link_0", iiwa), RigidTransform())
        (wsg,) = parser.AddModels(url=WSG_URL)
        plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa),
                         plant.GetFrameByName("body", wsg), X_7G())

    if with_environment:
        add_ground(plant, **({} if ground_rgba is None else {"rgba": ground_rgba}))
    bins = {}
    for spec in scenario.bins if with_environment else ():
        parser.SetAutoRenaming(True)
        (bin_instance,) = parser.AddModels(url=BIN_URL)
        plant.RenameModelInstance(bin_instance, spec.name)
        plant.WeldFrames(world, plant.GetFrameByName("bin_base", bin_instance), rigid_transform(spec.X_WB()))
        bins[spec.name] = bin_instance

    object_instance = body = None
    if with_object:
        (object_instance,) = parser.AddModels(url=obj.url)
        body = plant.GetBodyByName(obj.body, object_instance)
    plant.Finalize()
    if X_WO is not None and body is not None:
        plant.SetDefaultFloatingBaseBodyPose(body, rigid_transform(X_WO))
    if with_robot:
        plant.SetDefaultPositions(iiwa, np.asarray(scenario.iiwa_home, dtype=float))
        plant.SetDefaultPositions(wsg, np.array([-0.5, 0.5]) * scenario.gripper.open_width)
    return SceneHandles(plant, scene_graph, iiwa, wsg, bins, object_instance, body)


def add_ground(plant, size: float = 4.0, thickness: float = 0.1, rgba=(0.55, 0.55, 0.5, 1.0)) -> None:
    """A floor at z_W = 0 (the bins stand on it), so a dropped object lands instead of falling
    for ever; ``rgba`` is its colour."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import CoulombFriction

    X = RigidTransform(np.array([0.0, 0.0, -thickness / 2]))
    shape = Box(size, size, thickness)
    world = plant.world_body()
    plant.RegisterCollisionGeometry(world, X, shape, "ground", CoulombFriction(1.0, 1.0))
    plant.RegisterVisualGeometry(world, X, shape, "ground", np.asarray(rgba, dtype=float))


def add_renderer(scene_graph, name: str = "vtk", params=None) -> str:
    """Add Drake's VTK render engine to ``scene_graph`` (once) and return its name."""
    from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams

    if not scene_graph.HasRenderer(name):
        scene_graph.AddRenderer(name, MakeRenderEngineVtk(params or RenderEngineVtkParams()))
    return name


def make_rgbd_sensor(spec: CameraSpec, renderer: str, world_frame_id):
    """An ``RgbdSensor`` for one camera spec (pose X_WC by look-at, pinhole intrinsics)."""
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        RenderCameraCore,
    )
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    f = spec.focal_length()
    info = CameraInfo(spec.width, spec.height, f, f, spec.width / 2 - 0.5, spec.height / 2 - 0.5)
    near, far = spec.depth_range
    core = RenderCameraCore(renderer, info, ClippingRange(0.01, far + 1.0), rigid_transform(np.eye(4)))
    color = ColorRenderCamera(core, False)
    depth = DepthRenderCamera(core, DepthRange(near, far))
    return RgbdSensor(world_frame_id, rigid_transform(spec.X_WC()), color, depth)


def camera_specs(scenario: Scenario, include_picture: bool = True) -> list[CameraSpec]:
    specs = list(scenario.cameras)
    if include_picture and scenario.picture_camera is not None:
        specs.append(scenario.picture_camera)
    return specs


def add_cameras(builder, scene_graph, specs: list[CameraSpec], render_params=None) -> dict:
    """Add a renderer and one ``RgbdSensor`` per spec; ports are exported by camera name
    (``<name>.rgb``, ``<name>.depth``). Returns {name: sensor}."""
    renderer = add_renderer(scene_graph, params=render_params)
    sensors = {}
    for spec in specs:
        sensor = builder.AddSystem(make_rgbd_sensor(spec, renderer, scene_graph.world_frame_id()))
        sensor.set_name(spec.name)
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        builder.ExportOutput(sensor.color_image_output_port(), f"{spec.name}.rgb")
        builder.ExportOutput(sensor.depth_image_32F_output_port(), f"{spec.name}.depth")
        sensors[spec.name] = sensor
    return sensors


def random_drop_pose(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """X_WO above the first bin: uniform random rotation, centre drawn by the scenario's drop
    distribution (see :class:`~fvitgrasp.sim.scenario.DropSpec`).

    The draws are made in the same order for both distributions (rotation, then x, y), so a
    ``"centre"`` drop is the first release's drop for the same seed.
    """
    src = scenario.bins[0]
    X_WB = src.X_WB()
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    obj = get_object(scenario.object)
    drop = scenario.drop
    if drop.distribution == "whole-bin":
        R_BO = X_WB[:3, :3].T @ R
        footprint = np.abs(R_BO) @ np.asarray(obj.half_size)  # half extents of the AABB in B
        free = np.maximum(np.asarray(src.inner_size[:2]) / 2 - footprint[:2] - drop.wall_clearance, 0.0)
        xy = rng.uniform(-free, free)
    else:
        r = drop.xy_range
        xy = np.array([rng.uniform(-r, r), rng.uniform(-r, r)])
    p_B = np.array([xy[0], xy[1], src.floor_height + drop.height + obj.half_extent])
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = X_WB[:3, :3] @ p_B + X_WB[:3, 3]
    return X


SETTLE_SAMPLE_PERIOD = 0.1  # s between the drop's calm checks (DropSpec)
SETTLE_CALM_SAMPLES = 3


_DROP_DIAGRAMS: dict[str, tuple] = {}  # drop diagrams by scene (see _drop_diagram), oldest first
_DROP_DIAGRAMS_KEPT = 8
#: what a robotless drop diagram is built from (add_scene(with_robot=False)): the scenario's
#: other fields (the robot's, the cameras', the drop's seeded pose) reuse the same diagram
_DROP_DIAGRAM_FIELDS = ("object", "bins", "time_step", "contact_model", "discrete_contact_approximation")


def _drop_diagram(scenario: Scenario) -> tuple:
    """The bins and the object alone, (diagram, handles), built once per process for each
    object and bin layout: parsing the models took ~0.25 s a drop (a sixth of a synthetic
    scene's time on a 2-core CPU), and a drop simulated from a fresh context of the same
    diagram ends in the same pose, to the bit, as one from a diagram built for it."""
    from pydrake.systems.framework import DiagramBuilder

    parts = dataclasses.asdict(scenario)
    key = json.dumps({name: parts[name] for name in _DROP_DIAGRAM_FIELDS}, sort_keys=True, default=repr)
    if key not in _DROP_DIAGRAMS:
        builder = DiagramBuilder()
        handles = add_scene(builder, scenario, with_robot=False)
        _DROP_DIAGRAMS[key] = (builder.Build(), handles)
        while len(_DROP_DIAGRAMS) > _DROP_DIAGRAMS_KEPT:
            _DROP_DIAGRAMS.pop(next(iter(_DROP_DIAGRAMS)))
    return _DROP_DIAGRAMS[key]


def settle_object(scenario: Scenario) -> np.ndarray:
    """Drop the object (seeded random pose) into the first bin and simulate until it rests.

    Only the bins and the object are simulated (no robot), for ``scenario.drop.settle_time``
    seconds and on, while it is not calm, up to ``drop.max_settle_time`` (see
    :class:`~fvitgrasp.sim.scenario.DropSpec`). Returns the final X_WO (4x4).
    """
    from pydrake.systems.analysis import Simulator

    drop = scenario.drop
    rng = np.random.default_rng(scenario.seed)
    X_drop = random_drop_pose(scenario, rng)
    diagram, handles = _drop_diagram(scenario)
    plant, body = handles.plant, handles.object_body
    context = diagram.CreateDefaultContext()
    plant.SetFreeBodyPose(plant.GetMyMutableContextFromRoot(context), body, rigid_transform(X_drop))
    sim = Simulator(diagram, context)
    sim.Initialize()
    plant_context = plant.GetMyContextFromRoot(sim.get_context())
    # the checks stop the (discrete, 1 ms) plant at its own steps: a drop calm by settle_time
    # ends where one AdvanceTo(settle_time) left it, within 0.1 mm over 24 drops compared
    t = max(0.0, drop.settle_time - (SETTLE_CALM_SAMPLES - 1) * SETTLE_SAMPLE_PERIOD)
    calm: list[bool] = []
    while True:
        sim.AdvanceTo(t)
        V = plant.EvalBodySpatialVelocityInWorld(plant_context, body)
        calm.append(bool(np.linalg.norm(V.translational()) < drop.rest_speed
                         and np.linalg.norm(V.rotational()) < drop.rest_spin))
        done = t >= drop.settle_time - 1e-9 and all(calm[-SETTLE_CALM_SAMPLES:])
        if done or t >= drop.max_settle_time - 1e-9:
            break
        t = min(t + SETTLE_SAMPLE_PERIOD, drop.max_settle_time)
    return np.asarray(plant.EvalBodyPoseInWorld(plant_context, body).GetAsMatrix4())


def build_scene_diagram(scenario: Scenario, X_WO: np.ndarray, *, with_robot: bool = True,
                        include_picture: bool = True, render_params=None, ground_rgba=None):
    """A diagram of the scene and its cameras only (no controllers): for rendering datasets.

    ``render_params`` (``RenderEngineVtkParams``: lights) and ``ground_rgba`` (the floor's
    colour) vary the look. Returns (diagram, handles, {camera name: sensor}).
    """
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    handles = add_scene(builder, scenario, X_WO=X_WO, with_robot=with_robot, ground_rgba=ground_rgba)
    sensors = add_cameras(builder, handles.scene_graph, camera_specs(scenario, include_picture),
                          render_params)
    return builder.Build(), handles, sensors


@dataclass
class Station:
    """The built station diagram and the pieces an episode drives or reads."""

    scenario: Scenario
    diagram: object
    handles: SceneHandles
    sensors: dict
    iiwa_source: object
    wsg_source: object
    controller_plant: object
    meshcat: object | None = None
    visualizer: object | None = None
    extras: dict = field(default_factory=dict)

    @property
    def plant(self):
        return self.handles.plant

    @property
    def scene_graph(self):
        return self.handles.scene_graph


def make_controller_plant(scenario: Scenario):
    """iiwa 7 + WSG 50 (fingers welded, for its mass) welded to the world: the model the
    inverse-dynamics controller computes gravity and inertia from."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    parser = make_parser(plant, scenario.object)
    (iiwa,) = parser.AddModels(url=IIWA7_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa), RigidTransform())
    (wsg,) = parser.AddModels(url=WSG_WELDED_URL)
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa), plant.GetFrameByName("body", wsg), X_7G())
    plant.Finalize()
    return plant


def constant_trajectory(value, t_end: float = 1.0):
    """A PiecewisePolynomial that holds ``value`` (a vector) from t=0 to ``t_end``."""
    from pydrake.trajectories import PiecewisePolynomial

    v = np.asarray(value, dtype=float).reshape(-1, 1)
    return PiecewisePolynomial.FirstOrderHold([0.0, t_end], np.hstack([v, v]))


def build_station(scenario: Scenario, X_WO: np.ndarray, *, meshcat=None,
                  include_picture: bool = True, render_params=None) -> Station:
    """The full station: scene, cameras, iiwa and WSG controllers, optional Meshcat visualizer.

    The iiwa follows ``station.iiwa_source`` (a ``TrajectorySource`` of 7 joint positions,
    velocities taken as its derivative); the WSG opening follows ``station.wsg_source``. Both
    start by holding the home configuration / open gripper; an episode replaces their
    trajectories with ``UpdateTrajectory`` once it has a plan.
    """
    from pydrake.manipulation import SchunkWsgPositionController
    from pydrake.systems.controllers import InverseDynamicsController
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource

    builder = DiagramBuilder()
    handles = add_scene(builder, scenario, X_WO=X_WO, with_robot=True)
    plant = handles.plant
    sensors = add_cameras(builder, handles.scene_graph, camera_specs(scenario, include_picture),
                          render_params)

    controller_plant = make_controller_plant(scenario)
    n = controller_plant.num_positions()
    idc = builder.AddSystem(InverseDynamicsController(
        controller_plant, np.full(n, IIWA_KP), np.full(n, IIWA_KI), np.full(n, IIWA_KD), False))
    idc.set_name("iiwa_controller")
    builder.Connect(plant.get_state_output_port(handles.iiwa), idc.get_input_port_estimated_state())
    builder.Connect(idc.get_output_port_control(), plant.get_actuation_input_port(handles.iiwa))
    iiwa_source = builder.AddSystem(TrajectorySource(constant_trajectory(scenario.iiwa_home), 1))
    iiwa_source.set_name("iiwa_plan")
    builder.Connect(iiwa_source.get_output_port(), idc.get_input_port_desired_state())

    wsg_ctrl = builder.AddSystem(SchunkWsgPositionController(
        default_force_limit=scenario.gripper.force_limit))
    wsg_ctrl.set_name("wsg_controller")
    builder.Connect(plant.get_state_output_port(handles.wsg), wsg_ctrl.get_state_input_port())
    builder.Connect(wsg_ctrl.get_generalized_force_output_port(),
                    plant.get_actuation_input_port(handles.wsg))
    wsg_source = builder.AddSystem(TrajectorySource(constant_trajectory([scenario.gripper.open_width]), 0))
    wsg_source.set_name("wsg_plan")
    builder.Connect(wsg_source.get_output_port(), wsg_ctrl.get_desired_position_input_port())

    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, handles.scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1 / 30))
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(scenario, diagram, handles, sensors, iiwa_source, wsg_source,
                   controller_plant, meshcat, visualizer)
