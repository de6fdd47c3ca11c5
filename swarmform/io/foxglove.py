"""The swarm in Foxglove: a 3-D scene, transforms and poses in Foxglove's well-known schemas,
plus JSON channels of η and the safety margins to plot — live (WebSocket) or recorded (MCAP).

`SwarmScene` keeps every agent's latest state and telemetry and, at most once per control
period of *message* time, logs one frame to the channels of a `foxglove.Context`. What the
context is attached to decides where the frames go: the SDK's WebSocket server
(`serve_scene`, for `monitor --foxglove`) or its MCAP writer (`recording.mcap_io.Recorder`).
Frames are driven by arriving states and stamped with the time given with them, never by a
clock of their own, so a recording's scene is a function of its messages.

Channels (frame `world`: the swarm frame, ENU, metres, z up at `swarm.altitude_m`):

- `/swarm/scene` (`foxglove.SceneUpdate`): the entities below;
- `/tf` (`foxglove.FrameTransform`): `world → <id>` per drone (true position, else the
  estimate) and `world → formation` (t_x, t_y, φ);
- `/swarm/poses/true`, `/swarm/poses/estimate`, `/swarm/poses/reference`
  (`foxglove.PosesInFrame`): every drone;
- `/swarm/eta` (JSON): per agent and `mean`: `phi_deg`, `s_x`, `s_y`, `t_x_m`, `t_y_m` (φ in
  degrees, as the console shows it);
- `/swarm/margins` (JSON): `min_clearance_m`, `min_bound_margin_m`, `consensus_error`, and
  per pair `pairs.<a>-<b>`: distance − bound.

Scene entities: `obstacles` (cylinders), `drone/<id>` (true position: a sphere of the drone's
radius in its colour; estimate: a translucent sphere; reference: a small cube and a line to
it; the id), `formation` (outline: convex hull of the references, i.e. of the virtual rigid
body every agent plans to), `bounds` (each pair whose distance is within `TIGHT_MARGIN_M` of
its chance-constraint bound r_i + r_j + ε + ξ√λ_ij (eq. 21): a bar of the bound's length centred
between the two, orange when tight, red when broken), `links` (agent → neighbour lines coloured
by that agent's view of the neighbour: green fresh, amber when the state is older than
`runtime.stale_after_s` or more than `LOSSY_FRACTION` of the link's messages were dropped,
red when stale or lost).

Only this module imports the SDK, and its users import it lazily: agents never import
this module, and a process without `--foxglove` or a recorder never loads it.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import FrameTransformChannel, PosesInFrameChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from numpy.typing import NDArray

from swarmform.config.models import ETA_FIELDS, SwarmformConfig
from swarmform.io.metrics import chance_bound_m, consensus_errors
from swarmform.io.monitor import ObservableSwarm
from swarmform.io.outline import outline
from swarmform.io.palette import agent_colours
from swarmform.transport.messages import AgentState, Message, Telemetry

FloatArray = NDArray[np.float64]

WORLD = "world"
DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""
TIGHT_MARGIN_M = 1.0
"""A pair is drawn with its bound when its distance is within this of the bound."""
LOSSY_FRACTION = 0.2
SCENE_TOPIC = "/swarm/scene"
TF_TOPIC = "/tf"
POSE_TOPICS = {
    "true": "/swarm/poses/true",
    "estimate": "/swarm/poses/estimate",
    "reference": "/swarm/poses/reference",
}
ETA_TOPIC = "/swarm/eta"
MARGINS_TOPIC = "/swarm/margins"
WELL_KNOWN = {
    SCENE_TOPIC: "foxglove.SceneUpdate",
    TF_TOPIC: "foxglove.FrameTransform",
    **{topic: "foxglove.PosesInFrame" for topic in POSE_TOPICS.values()},
}
"""Topic → schema name of the well-known channels (tests and the layout use it)."""

_GREEN = (0.2, 0.75, 0.3)
_AMBER = (1.0, 0.65, 0.0)
_RED = (0.9, 0.1, 0.1)


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def _timestamp(time_ns: int) -> Timestamp:
    return Timestamp(time_ns // 1_000_000_000, time_ns % 1_000_000_000)


def _yaw(phi_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(phi_rad / 2.0), w=math.cos(phi_rad / 2.0))


def _pose(x_m: float, y_m: float, z_m: float, phi_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=_yaw(phi_rad))


def eta_schema(agent_ids: tuple[str, ...]) -> dict[str, Any]:
    """JSON Schema of `/swarm/eta` (one object per agent)."""
    per_agent = {
        "type": "object",
        "properties": {
            "phi_deg": {"type": "number"},
            "s_x": {"type": "number"},
            "s_y": {"type": "number"},
            "t_x_m": {"type": "number"},
            "t_y_m": {"type": "number"},
        },
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "swarmform.Eta",
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "mean": per_agent,
            **{i: per_agent for i in agent_ids},
        },
    }


MARGINS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "swarmform.Margins",
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "min_clearance_m": {"type": ["number", "null"]},
        "min_bound_margin_m": {"type": ["number", "null"]},
        "consensus_error": {"type": "number"},
        "pairs": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
    },
}


@dataclass(frozen=True)
class _Drone:
    agent_id: str
    radius_m: float
    colour: tuple[float, float, float]


class SwarmScene:
    """Latest states → Foxglove frames on the channels of `context` (module doc)."""

    def __init__(self, config: SwarmformConfig, context: foxglove.Context) -> None:
        self.config = config
        ids = config.swarm.agent_ids
        self._drones = [
            _Drone(i, config.swarm.agent(i).radius_m, c)
            for i, c in zip(ids, agent_colours(len(ids)), strict=True)
        ]
        self._radii = np.array([d.radius_m for d in self._drones])
        self._altitude_m = config.swarm.altitude_m
        self._period_ns = round(config.controller.dt_s * 1e9)
        self._states: dict[str, AgentState] = {}
        self._telemetry: dict[str, Telemetry] = {}
        self._last_frame_ns: int | None = None
        self._first_ns: int | None = None
        self._lock = threading.Lock()
        self.frames = 0
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self._tf = FrameTransformChannel(TF_TOPIC, context=context)
        self._poses = {
            kind: PosesInFrameChannel(topic, context=context) for kind, topic in POSE_TOPICS.items()
        }
        self._eta = foxglove.Channel(ETA_TOPIC, schema=eta_schema(ids), context=context)
        self._margins = foxglove.Channel(MARGINS_TOPIC, schema=MARGINS_SCHEMA, context=context)
        self._obstacles = self._obstacle_entity_parts()

    def on_message(self, msg: Message, time_ns: int) -> None:
        """Keep `msg` if it is a state or telemetry; log a frame stamped `time_ns` when a state
        arrives a control period or more after the last frame (and every agent has spoken)."""
        if isinstance(msg, Telemetry):
            with self._lock:
                self._telemetry[msg.sender_id] = msg
            return
        if not isinstance(msg, AgentState):
            return
        with self._lock:
            if msg.sender_id not in self.config.swarm.agent_ids:
                return
            self._states[msg.sender_id] = msg
            due = self._last_frame_ns is None or time_ns - self._last_frame_ns >= self._period_ns
            if not due or len(self._states) < len(self._drones):
                return
            self._last_frame_ns = time_ns
            if self._first_ns is None:
                self._first_ns = time_ns
            states = [self._states[d.agent_id] for d in self._drones]
            telemetry = dict(self._telemetry)
            self.frames += 1
        self._log_frame(states, telemetry, time_ns)

    # -- one frame -------------------------------------------------------------------------

    def _log_frame(
        self, states: list[AgentState], telemetry: Mapping[str, Telemetry], time_ns: int
    ) -> None:
        stamp = _timestamp(time_ns)
        z = self._altitude_m
        nan2 = (math.nan, math.nan)
        estimate = np.array([s.position_m if s.position_valid else nan2 for s in states])
        truth = np.array(
            [
                s.true_position_m if s.true_position_m is not None and s.position_valid else nan2
                for s in states
            ]
        )
        shown = np.where(np.isfinite(truth), truth, estimate)
        reference = np.array([s.reference_m for s in states])
        etas = np.array([s.eta for s in states])
        covariance = np.array([s.covariance_matrix_m2 for s in states])
        bound_m = chance_bound_m(covariance[None], self._radii, self.config)[0]
        ia, ib = np.triu_indices(len(states), k=1)
        gap = shown[ia] - shown[ib]
        distance_m = np.hypot(gap[:, 0], gap[:, 1])

        entities = [
            SceneEntity(timestamp=stamp, frame_id=WORLD, id="obstacles", **self._obstacles),
            *self._drone_entities(states, shown, estimate, reference, stamp),
            self._formation_entity(reference, stamp),
            self._bound_entity(shown, ia, ib, distance_m, bound_m, stamp),
            self._link_entity(states, shown, telemetry, stamp),
        ]
        self._scene.log(SceneUpdate(entities=entities), log_time=time_ns)

        mean_eta = etas.mean(axis=0)
        self._tf.log(
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=WORLD,
                child_frame_id="formation",
                translation=Vector3(x=float(mean_eta[3]), y=float(mean_eta[4]), z=z),
                rotation=_yaw(float(mean_eta[0])),
            ),
            log_time=time_ns,
        )
        for drone, position in zip(self._drones, shown, strict=True):
            if np.isfinite(position).all():
                self._tf.log(
                    FrameTransform(
                        timestamp=stamp,
                        parent_frame_id=WORLD,
                        child_frame_id=drone.agent_id,
                        translation=Vector3(x=float(position[0]), y=float(position[1]), z=z),
                        rotation=_yaw(float(mean_eta[0])),
                    ),
                    log_time=time_ns,
                )
        for kind, points in (("true", truth), ("estimate", estimate), ("reference", reference)):
            poses = [
                _pose(float(p[0]), float(p[1]), z, float(e[0]))
                for p, e in zip(points, etas, strict=True)
                if np.isfinite(p).all()
            ]
            self._poses[kind].log(
                PosesInFrame(timestamp=stamp, frame_id=WORLD, poses=poses), log_time=time_ns
            )

        t_s = (time_ns - (self._first_ns or time_ns)) * 1e-9
        eta_doc: dict[str, Any] = {"t_s": t_s}
        named = [
            ("mean", mean_eta),
            *((d.agent_id, e) for d, e in zip(self._drones, etas, strict=True)),
        ]
        for name, eta in named:
            values = dict(zip(ETA_FIELDS, (float(v) for v in eta), strict=True))
            eta_doc[name] = {
                "phi_deg": math.degrees(values["phi"]),
                "s_x": values["s_x"],
                "s_y": values["s_y"],
                "t_x_m": values["t_x"],
                "t_y_m": values["t_y"],
            }
        self._eta.log(json.dumps(eta_doc).encode(), log_time=time_ns)
        eps_m = self.config.controller.clearance_m
        contact = self._radii[ia] + self._radii[ib]
        clearance = distance_m - (contact + eps_m)
        ref_gap = reference[ia] - reference[ib]
        ref_margin = np.hypot(ref_gap[:, 0], ref_gap[:, 1]) - bound_m
        pairs = {
            f"{self._drones[a].agent_id}-{self._drones[b].agent_id}": _finite(m)
            for a, b, m in zip(ia, ib, distance_m - bound_m, strict=True)
        }
        margins = {
            "t_s": t_s,
            "min_clearance_m": _finite_min(clearance),
            "min_bound_margin_m": _finite_min(ref_margin),
            "consensus_error": float(consensus_errors(etas[None])[0]),
            "pairs": pairs,
        }
        self._margins.log(json.dumps(margins).encode(), log_time=time_ns)

    def _obstacle_entity_parts(self) -> dict[str, Any]:
        height_m = 2.0 * self._altitude_m
        cylinders = [
            CylinderPrimitive(
                pose=_pose(o.x_m, o.y_m, height_m / 2.0),
                size=Vector3(x=2 * o.radius_m, y=2 * o.radius_m, z=height_m),
                bottom_scale=1.0,
                top_scale=1.0,
                color=_colour((0.35, 0.35, 0.35), 0.9),
            )
            for o in self.config.all_obstacles()
        ]
        return {"cylinders": cylinders}

    def _drone_entities(
        self,
        states: list[AgentState],
        shown: FloatArray,
        estimate: FloatArray,
        reference: FloatArray,
        stamp: Timestamp,
    ) -> list[SceneEntity]:
        z = self._altitude_m
        entities = []
        for k, drone in enumerate(self._drones):
            spheres, cubes, lines, texts = [], [], [], []
            d = 2.0 * drone.radius_m
            if np.isfinite(shown[k]).all():
                x, y = float(shown[k][0]), float(shown[k][1])
                healthy = states[k].healthy
                spheres.append(
                    SpherePrimitive(
                        pose=_pose(x, y, z),
                        size=Vector3(x=d, y=d, z=d),
                        color=_colour(drone.colour if healthy else _RED),
                    )
                )
                texts.append(
                    TextPrimitive(
                        pose=_pose(x, y, z + d),
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=_colour((1.0, 1.0, 1.0)),
                        text=f"{drone.agent_id} {states[k].mode}",
                    )
                )
            if np.isfinite(estimate[k]).all():
                spheres.append(
                    SpherePrimitive(
                        pose=_pose(float(estimate[k][0]), float(estimate[k][1]), z),
                        size=Vector3(x=d, y=d, z=d),
                        color=_colour(drone.colour, 0.3),
                    )
                )
                rx, ry = float(reference[k][0]), float(reference[k][1])
                cubes.append(
                    CubePrimitive(
                        pose=_pose(rx, ry, z),
                        size=Vector3(x=0.25, y=0.25, z=0.25),
                        color=_colour(drone.colour, 0.8),
                    )
                )
                lines.append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        thickness=2.0,
                        scale_invariant=True,
                        points=[
                            Point3(x=float(estimate[k][0]), y=float(estimate[k][1]), z=z),
                            Point3(x=rx, y=ry, z=z),
                        ],
                        color=_colour(drone.colour, 0.8),
                    )
                )
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id=WORLD,
                    id=f"drone/{drone.agent_id}",
                    spheres=spheres,
                    cubes=cubes,
                    lines=lines,
                    texts=texts,
                )
            )
        return entities

    def _formation_entity(self, reference: FloatArray, stamp: Timestamp) -> SceneEntity:
        ring = outline(reference)
        lines = []
        if ring is not None:
            z = self._altitude_m
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=2.0,
                    scale_invariant=True,
                    points=[Point3(x=float(p[0]), y=float(p[1]), z=z) for p in ring],
                    color=_colour((0.8, 0.8, 0.8), 0.8),
                )
            )
        return SceneEntity(timestamp=stamp, frame_id=WORLD, id="formation", lines=lines)

    def _bound_entity(
        self,
        shown: FloatArray,
        ia: NDArray[np.intp],
        ib: NDArray[np.intp],
        distance_m: FloatArray,
        bound_m: FloatArray,
        stamp: Timestamp,
    ) -> SceneEntity:
        """A bar of length bound_ij between each tight pair, centred on their midpoint: the
        two drones' centres inside its ends mean eq. 21's bound is broken."""
        z = self._altitude_m
        points: list[Point3] = []
        colours: list[Color] = []
        texts = []
        for a, b, dist, bound in zip(ia, ib, distance_m, bound_m, strict=True):
            margin = float(dist - bound)
            if not math.isfinite(margin) or margin > TIGHT_MARGIN_M or dist <= 0.0:
                continue
            mid = (shown[a] + shown[b]) / 2.0
            unit = (shown[b] - shown[a]) / dist
            ends = (mid - unit * bound / 2.0, mid + unit * bound / 2.0)
            colour = _colour(_RED if margin < 0.0 else _AMBER, 0.9)
            for end in ends:
                points.append(Point3(x=float(end[0]), y=float(end[1]), z=z + 0.05))
                colours.append(colour)
            texts.append(
                TextPrimitive(
                    pose=_pose(float(mid[0]), float(mid[1]), z + 0.3),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=colour,
                    text=f"{margin:+.2f} m",
                )
            )
        lines = _line_list(points, colours, 6.0)
        return SceneEntity(timestamp=stamp, frame_id=WORLD, id="bounds", lines=lines, texts=texts)

    def _link_entity(
        self,
        states: list[AgentState],
        shown: FloatArray,
        telemetry: Mapping[str, Telemetry],
        stamp: Timestamp,
    ) -> SceneEntity:
        """Receiver → sender lines coloured by the receiver's telemetry of that link."""
        z = self._altitude_m - 0.1
        index = {d.agent_id: k for k, d in enumerate(self._drones)}
        stale_s = self.config.runtime.stale_after_s
        points: list[Point3] = []
        colours: list[Color] = []
        for receiver, tele in telemetry.items():
            r = index.get(receiver)
            if r is None or not np.isfinite(shown[r]).all():
                continue
            for sender, status in tele.neighbours.items():
                s = index.get(sender)
                if s is None or not np.isfinite(shown[s]).all():
                    continue
                counters = tele.links.get(sender, {})
                delivered = float(counters.get("delivered", 0.0))
                dropped = float(counters.get("dropped", 0.0)) + float(
                    counters.get("partitioned", 0.0)
                )
                loss = dropped / (delivered + dropped) if delivered + dropped > 0 else 0.0
                if not status.alive or status.stale:
                    rgb = _RED
                elif status.age_s > stale_s or loss > LOSSY_FRACTION:
                    rgb = _AMBER
                else:
                    rgb = _GREEN
                # Each direction drawn on its half, so both ends' views show.
                mid = (shown[r] + shown[s]) / 2.0
                points += [
                    Point3(x=float(shown[r][0]), y=float(shown[r][1]), z=z),
                    Point3(x=float(mid[0]), y=float(mid[1]), z=z),
                ]
                colours += [_colour(rgb, 0.7), _colour(rgb, 0.7)]
        return SceneEntity(
            timestamp=stamp, frame_id=WORLD, id="links", lines=_line_list(points, colours, 1.5)
        )


def _line_list(
    points: list[Point3], colours: list[Color], thickness: float
) -> list[LinePrimitive]:
    """Segments between successive pairs of `points`, one colour a point; none without
    points (a primitive with no points is not drawn anyway, but costs the message)."""
    if not points:
        return []
    return [
        LinePrimitive(
            type=LinePrimitiveLineType.LineList,
            thickness=thickness,
            scale_invariant=True,
            points=points,
            colors=colours,
        )
    ]


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _finite_min(values: FloatArray) -> float | None:
    known = values[np.isfinite(values)]
    return float(known.min()) if known.size else None


@dataclass
class LiveScene:
    """A Foxglove WebSocket server on 127.0.0.1 and the scene logging to it."""

    scene: SwarmScene
    server: Any
    context: foxglove.Context

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def attach(self, bus: ObservableSwarm, now_ns: Callable[[], int]) -> None:
        """Feed the scene from `bus`'s states and telemetry, stamped by `now_ns` (Unix ns)."""
        bus.subscribe_states(lambda msg: self.scene.on_message(msg, now_ns()))
        bus.subscribe_telemetry(lambda msg: self.scene.on_message(msg, now_ns()))

    def stop(self) -> None:
        self.server.stop()


def serve_scene(config: SwarmformConfig, port: int, host: str = "127.0.0.1") -> LiveScene:
    """Start the SDK's WebSocket server on `host:port` (0: any free port) with the scene's
    channels; Foxglove connects with "Open connection → Foxglove WebSocket"."""
    context = foxglove.Context()
    scene = SwarmScene(config, context)
    server = foxglove.start_server(
        name=f"swarmform {config.swarm.name}", host=host, port=port, context=context
    )
    return LiveScene(scene, server, context)


def layout() -> Any:
    """The Foxglove layout shipped as `docs/foxglove/swarmform-layout.json`: the 3-D scene
    (top view of `world`) beside plots of the margins, the consensus error and mean η."""
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]]) -> Any:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=v, label=label) for v, label in series]
            ),
        )

    margins = plot(
        "margins (m): < 0 = violated",
        [
            (f"{MARGINS_TOPIC}.min_clearance_m", "min clearance (ε)"),
            (f"{MARGINS_TOPIC}.min_bound_margin_m", "planner bound margin (eq. 21)"),
        ],
    )
    consensus = plot("consensus error", [(f"{MARGINS_TOPIC}.consensus_error", "max ‖η_i − η_j‖")])
    eta = plot(
        "mean η",
        [
            (f"{ETA_TOPIC}.mean.phi_deg", "φ (°)"),
            (f"{ETA_TOPIC}.mean.s_x", "s_x"),
            (f"{ETA_TOPIC}.mean.s_y", "s_y"),
            (f"{ETA_TOPIC}.mean.t_y_m", "t_y (m)"),
        ],
    )
    scene = fl.ThreeDeePanel(
        title="swarm",
        config=fl.ThreeDeeConfig(fixed_frame=WORLD, follow_tf=WORLD, follow_mode="follow-none"),
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=scene),
                fl.SplitItem(
                    proportion=1,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[fl.SplitItem(content=p) for p in (margins, consensus, eta)],
                    ),
                ),
            ],
        )
    )


def layout_text() -> str:
    """`layout()` as the indented JSON written to the docs."""
    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"
