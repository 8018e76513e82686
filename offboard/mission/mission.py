"""Mission files: parse, build a C^3 reference trajectory (snap finite) with a C^2 heading, validate
before flight.

``frame: relative`` (default): coordinates are metres from the vehicle's start, ``forward_m``
(along its start heading), ``right_m``, ``up_m``; headings and bearings clockwise from the start
heading. ``frame: local``: ``north_m``, ``east_m``, ``up_m`` from the NED origin; from north.
The mission is built in its own frame (relative: the start frame at the NED origin, heading 0, where
both frames coincide); ``placement.place_mission`` moves a relative one to the vehicle at flight
start. Internally everything is the paper frame (x north/forward, y west/left, z up, ``frames``):
p_paper = (north, -east, up), psi_paper = -heading; ``Mission`` reports positions in NED.
Every error is a ``MissionError`` (a ``ConfigError``) reading ``file:line: key: message``.
See docs/missions.md for the schema and the guarantees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from offboard.geofence import Geofence
from offboard.control.reference import Trajectory, _flat_table, derivative_table
from offboard.model.frames import world_paper_to_ned
from offboard.model.params import VehicleParams
from offboard.mission.pieces import (CircleCurve, Hermite9, Hold, LemniscateCurve, Line, MinSnapSpline,
                                     R1_PEAK, PaperHelix, PhaseCurve, PhaseRamp, Piece, YawProfile, YawRate,
                                     YawTangent, YawTurn)
from offboard.mission.yaml_lines import LineSection, MissionError, load_with_lines

SEGMENT_TYPES = ("takeoff", "hover", "helix", "circle", "lemniscate", "waypoints", "land")
FRAMES = ("relative", "local")
YAW_KEYS = ("yaw_deg", "face", "yaw_rate_deg_s")  # at most one per segment; none: heading held
LIMIT_MARGIN = 0.97        # time-scaled pieces aim at 97% of a limit (sampling never overshoots it)
CHECK_DT_S = 0.01          # validation sampling step
CHECK_CHUNK = 20000        # validation samples evaluated at once (memory bounded)
MIN_WAYPOINT_GAP_M = 0.05  # consecutive points closer than this are an error
_FENCE_KEYS = {"takeoff": "up_m", "land": "up_m", "circle": "radius_m", "helix": "radius_m",
               "lemniscate": "length_m", "waypoints": "points"}  # blamed when a segment leaves the fence


@dataclass(frozen=True)
class Limits:
    """Kinematic limits the reference must respect (all magnitudes, >= 0)."""
    max_speed_m_s: float = 3.0
    max_accel_m_s2: float = 3.0
    max_climb_m_s: float = 2.0
    max_descent_m_s: float = 1.0
    max_tilt_deg: float = 35.0
    max_yaw_rate_deg_s: float = 60.0
    max_yaw_accel_deg_s2: float = 120.0


@dataclass(frozen=True)
class Axes:
    """The horizontal keys of a frame: positions (``first``, ``second``, ``up_m``), fence bounds
    (``<first>_min_m`` ...), and the words errors use."""
    frame: str
    first: str    # north_m | forward_m: paper x
    second: str   # east_m | right_m: paper -y
    heading_from: str

    def fence_key(self, field_name: str) -> str:
        """Geofence field (north_min_m, east_max_m, up_*) -> this frame's file key."""
        for mine, paper in ((self.first, "north_m"), (self.second, "east_m")):
            if field_name.startswith(paper[:-2]):
                return mine[:-2] + field_name[len(paper) - 2:]
        return field_name


AXES = {"local": Axes("local", "north_m", "east_m", "north"),
        "relative": Axes("relative", "forward_m", "right_m", "the start heading")}


@dataclass(frozen=True)
class MissionSegment:
    """One flown piece. ``type`` is a file segment type or ``brake`` (inserted after a paper helix)."""
    index: int              # position in Mission.segments
    file_index: int         # index in the file's segments list
    type: str
    name: str
    line: int               # line of the segment in the file
    t_start_s: float
    t_end_s: float
    start_ned_m: np.ndarray
    end_ned_m: np.ndarray
    smooth_entry: bool      # False only for a `start: paper` helix (Eq. (26) entered with a jump)

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s


class MissionTrajectory(Trajectory):
    """Piecewise reference over [0, duration_s]; before 0 the start point at rest; after the end the
    final point at rest, or (a mission ending in motion: the paper's helix) the last piece extended.
    The heading (``yaw``): each piece's profile; before 0 the first one's start, after the end held."""

    def __init__(self, pieces: list[Piece], t_starts_s: np.ndarray, ends_at_rest: bool,
                 yaws: list[YawProfile] | None = None):
        self.pieces = list(pieces)
        self.yaws = list(yaws) if yaws is not None else [YawTurn(0.0, 0.0, 1.0) for _ in self.pieces]
        self.t_starts_s = np.asarray(t_starts_s, dtype=float)
        self.duration_s = float(self.t_starts_s[-1] + self.pieces[-1].duration_s)
        self.ends_at_rest = ends_at_rest
        self._p_start = self.pieces[0].state_at(0.0)[0]
        self._p_end = self.pieces[-1].state_at(self.pieces[-1].duration_s)[0]

    def derivs(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = [np.zeros((len(t), 3)) for _ in range(5)]
        last = len(self.pieces) - 1
        for i, piece in enumerate(self.pieces):
            t0 = self.t_starts_s[i]
            if i < last:
                m = (t >= t0) & (t < self.t_starts_s[i + 1])
            elif self.ends_at_rest:
                m = (t >= t0) & (t < self.duration_s)
            else:
                m = t >= t0
            if i == 0:
                m &= t >= 0.0
            if np.any(m):
                for o, d in zip(out, piece.derivs(t[m] - t0)):
                    o[m] = d
        before = t < 0.0
        out[0][before] = self._p_start
        if self.ends_at_rest:
            out[0][t >= self.duration_s] = self._p_end
        return tuple(out)

    def yaw(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = [np.zeros(len(t)) for _ in range(3)]
        last = len(self.pieces) - 1
        for i, prof in enumerate(self.yaws):
            t0 = self.t_starts_s[i]
            m = (t >= t0) & (t < self.t_starts_s[i + 1]) if i < last else t >= t0
            if i == 0:
                m |= t < t0
            if np.any(m):
                for o, d in zip(out, prof.yaw(t[m] - t0)):
                    o[m] = d
        return tuple(out)


@dataclass
class Mission:
    name: str
    path: str
    description: str
    start_ned_m: np.ndarray       # in the mission's frame (relative: the start frame's origin, zeros)
    limits: Limits
    geofence: Geofence
    segments: list[MissionSegment]
    ends_at_rest: bool
    _trajectory: MissionTrajectory = field(repr=False)
    frame: str = "local"          # "relative": place it at the vehicle (placement.place_mission)

    @property
    def duration_s(self) -> float:
        return self._trajectory.duration_s

    def trajectory(self) -> MissionTrajectory:
        return self._trajectory

    def segment_at(self, t_s: float) -> tuple[int, str]:
        """(index, name) of the segment flown at mission time t_s (clamped to the first / last)."""
        starts = [s.t_start_s for s in self.segments]
        i = int(np.clip(np.searchsorted(starts, float(t_s), side="right") - 1, 0, len(self.segments) - 1))
        return i, self.segments[i].name


# ----------------------------------------------------------------------------------------------
# parsing helpers

def _paper_from_neu(north_m: float, east_m: float, up_m: float) -> np.ndarray:
    return np.array([north_m, -east_m, up_m])


def _ned(p_paper: np.ndarray) -> np.ndarray:
    return world_paper_to_ned(p_paper)


def _position(sec: LineSection, axes: Axes) -> np.ndarray:
    _refuse_other_frame(sec, axes)
    p = _paper_from_neu(sec.float(axes.first), sec.float(axes.second), sec.float("up_m"))
    sec.finish()
    return p


def _refuse_other_frame(sec: LineSection, axes: Axes) -> None:
    """A key of the other frame is an error that says which frame it belongs to."""
    other = AXES["local" if axes.frame == "relative" else "relative"]
    for key in sec.data:
        k = str(key)
        if k.startswith((other.first[:-2], other.second[:-2])):
            raise sec.error(k, f"a frame: {other.frame} key, but this mission is frame: {axes.frame}"
                            f"{' (the default)' if axes.frame == 'relative' else ''}: write {axes.first}, "
                            f"{axes.second}, up_m, or set frame: {other.frame}")


def _opt_float(sec: LineSection, key: str, **kw) -> float | None:
    return sec.float(key, **kw) if sec.has(key) else _mark_used(sec, key)


def _mark_used(sec: LineSection, key: str) -> None:
    sec._used.add(key)  # noqa: SLF001 - optional key absent: nothing to consume
    return None


def _limits(sec: LineSection, params: VehicleParams) -> Limits:
    d = Limits()
    lim = Limits(
        max_yaw_rate_deg_s=sec.float("max_yaw_rate_deg_s", d.max_yaw_rate_deg_s, lo=0.0, lo_open=True),
        max_yaw_accel_deg_s2=sec.float("max_yaw_accel_deg_s2", d.max_yaw_accel_deg_s2, lo=0.0, lo_open=True),
        max_speed_m_s=sec.float("max_speed_m_s", d.max_speed_m_s, lo=0.0, lo_open=True),
        max_accel_m_s2=sec.float("max_accel_m_s2", d.max_accel_m_s2, lo=0.0, lo_open=True),
        max_climb_m_s=sec.float("max_climb_m_s", d.max_climb_m_s, lo=0.0, lo_open=True),
        max_descent_m_s=sec.float("max_descent_m_s", d.max_descent_m_s, lo=0.0, lo_open=True),
        max_tilt_deg=sec.float("max_tilt_deg", d.max_tilt_deg, lo=0.0, lo_open=True, hi=80.0),
    )
    sec.finish()
    up_accel = 4.0 * params.thrust_coeff_n * params.u_max / params.mass_kg - params.gravity_m_s2
    if lim.max_accel_m_s2 > up_accel:
        raise sec.error("max_accel_m_s2", f"{lim.max_accel_m_s2} m/s^2 exceeds what u_max = {params.u_max} "
                        f"allows upward ({up_accel:.2f} m/s^2)")
    return lim


def _geofence(sec: LineSection, axes: Axes) -> Geofence:
    """The file's fence in the mission's frame (relative: forward/right bounds in the north/east slots)."""
    _refuse_other_frame(sec, axes)
    k = axes.fence_key
    g = Geofence(north_min_m=_opt_float(sec, k("north_min_m")), north_max_m=_opt_float(sec, k("north_max_m")),
                 east_min_m=_opt_float(sec, k("east_min_m")), east_max_m=_opt_float(sec, k("east_max_m")),
                 up_min_m=sec.float("up_min_m", 0.0), up_max_m=_opt_float(sec, "up_max_m"))
    sec.finish()
    for lo, hi in (("north_min_m", "north_max_m"), ("east_min_m", "east_max_m"), ("up_min_m", "up_max_m")):
        a, b = getattr(g, lo), getattr(g, hi)
        if a is not None and b is not None and not a < b:
            raise sec.error(k(hi), f"must be above {k(lo)} ({b} <= {a})")
    return g


def _bearing_unit(bearing_deg: float) -> np.ndarray:
    """Horizontal unit vector (paper frame) of a bearing, degrees clockwise from north."""
    b = math.radians(bearing_deg)
    return np.array([math.cos(b), -math.sin(b), 0.0])


# ----------------------------------------------------------------------------------------------
# the builder

@dataclass
class _Built:
    piece: Piece
    type: str
    name: str
    file_index: int
    line: int
    smooth_entry: bool = True
    check_key: str = ""   # the field blamed when the piece breaks a limit
    check_line: int = 0   # its line (the segment's when the key is absent)
    fence_key: str = ""   # the field blamed when the piece leaves the geofence
    fence_line: int = 0
    yaw: YawProfile | None = None  # the heading over the piece
    yaw_key: str = ""     # the field blamed when the heading breaks a yaw limit
    yaw_line: int = 0


class _Builder:
    def __init__(self, path: str, params: VehicleParams, limits: Limits, fence: Geofence, start: np.ndarray,
                 axes: Axes):
        self.path, self.params, self.limits, self.fence = path, params, limits, fence
        self.axes = axes
        self.start = start
        self.p = start.copy()           # end point of the pieces built so far (paper frame)
        self.psi = 0.0                  # heading at the end of the pieces built so far (paper yaw)
        self.moving: tuple | None = None  # end state when the last piece ends in motion
        self.built: list[_Built] = []

    # one segment ------------------------------------------------------------------------------
    def segment(self, seg: LineSection, i: int) -> None:
        kind = seg.str("type", choices=SEGMENT_TYPES)
        name = seg.str("name", f"{i}:{kind}")
        paper = kind == "helix" and seg.has("start") and seg.data.get("start") == "paper"
        if self.moving is not None and not paper:
            self._brake(seg, i, name)
        getattr(self, f"_{kind}")(seg, i, name)
        self._yaw(seg, self.built[-1])
        seg.finish()

    def _yaw(self, seg: LineSection, b: _Built) -> None:
        """The heading over the segment's piece: yaw_deg (turn to it at the start, then hold),
        face: velocity (along the path), yaw_rate_deg_s (ramped rate), or held (none given).
        Headings clockwise seen from above (NED yaw) in the file; paper yaw psi = -heading."""
        given = [k for k in YAW_KEYS if seg.has(k)]
        for k in YAW_KEYS:
            if k not in given:
                _mark_used(seg, k)
        if len(given) > 1:
            raise seg.error(given[1], f"give at most one of {', '.join(YAW_KEYS)} (got {', '.join(given)})")
        T = b.piece.duration_s
        rate = LIMIT_MARGIN * math.radians(self.limits.max_yaw_rate_deg_s)
        accel = LIMIT_MARGIN * math.radians(self.limits.max_yaw_accel_deg_s2)
        key = given[0] if given else ""
        if key == "yaw_deg":
            prof = self._turn_to(seg, "yaw_deg", -math.radians(seg.float("yaw_deg", lo=-360.0, hi=360.0)), T,
                                 rate, accel, "")
        elif key == "face" and isinstance(b.piece, MinSnapSpline) and len(b.piece.times_s) == 1:
            # one waypoint: a straight line (from rest to rest), its direction fixed: turn to it at the start
            seg.str("face", choices=("velocity",))
            d_xy = b.piece.state_at(T)[0][0:2] - b.piece.state_at(0.0)[0][0:2]
            if float(np.hypot(d_xy[0], d_xy[1])) < MIN_WAYPOINT_GAP_M:
                raise seg.error("face", "face: velocity: the waypoint lies straight above or below, the path "
                                "has no horizontal direction; use yaw_deg or yaw_rate_deg_s")
            prof = self._turn_to(seg, "face", math.atan2(d_xy[1], d_xy[0]), T, rate, accel, "to the path: ")
        elif key == "face":
            seg.str("face", choices=("velocity",))
            if not isinstance(b.piece, PhaseCurve):
                raise seg.error("face", "face: velocity needs a path with a direction where it starts at rest: a "
                                "circle, helix (start: smooth), lemniscate or one waypoint (a straight line); "
                                "use yaw_deg or yaw_rate_deg_s, or one waypoint per segment")
            try:
                probe = YawTangent(b.piece, self.psi, 1.0)
            except ValueError as exc:
                raise seg.error("face", f"{exc} (a lemniscate needs width_m > 0)") from exc
            blend = max(b.piece.ramp.Tr, Line.min_duration_s(abs(probe.offset), rate, accel))
            if blend > T + 1e-9:
                raise seg.error("face", f"turning to the path ({math.degrees(abs(probe.offset)):.1f} deg) takes "
                                f"{blend:.2f} s, longer than the segment ({T:.2f} s)")
            prof = YawTangent(b.piece, self.psi, blend)
        elif key == "yaw_rate_deg_s":
            w_deg = seg.float("yaw_rate_deg_s")
            if abs(w_deg) > self.limits.max_yaw_rate_deg_s:
                raise seg.error("yaw_rate_deg_s", f"{abs(w_deg)} deg/s exceeds limits.max_yaw_rate_deg_s "
                                f"({self.limits.max_yaw_rate_deg_s:g})")
            w = -math.radians(w_deg)
            ramp = max(0.5, abs(w) * R1_PEAK / accel)
            if w and 2.0 * ramp > T + 1e-9:
                raise seg.error("yaw_rate_deg_s", f"the rate ramps take 2 x {ramp:.2f} s, longer than the "
                                f"segment ({T:.2f} s)")
            prof = YawRate(self.psi, PhaseRamp(w, ramp, T)) if w else YawTurn(self.psi, self.psi, 1.0)
        else:
            prof = YawTurn(self.psi, self.psi, 1.0)
        b.yaw, b.yaw_key = prof, seg.key_path(key or "type")
        b.yaw_line = seg.line_of(key) if key else seg.line
        self.psi = float(prof.yaw(np.array([T]))[0][0])

    def _turn_to(self, seg: LineSection, key: str, target: float, T: float, rate: float, accel: float,
                 what: str) -> YawTurn:
        """From the heading at the segment's start to ``target`` (paper yaw) the shorter way, within the
        yaw limits, then held; an error at ``key`` when the turn does not fit the segment."""
        d = (target - self.psi + math.pi) % (2.0 * math.pi) - math.pi
        T_turn = Line.min_duration_s(abs(d), rate, accel) if d else 1.0
        if d and T_turn > T + 1e-9:
            raise seg.error(key, f"turning {what}{math.degrees(abs(d)):.1f} deg takes {T_turn:.2f} s within "
                            f"limits.max_yaw_rate_deg_s / max_yaw_accel_deg_s2, longer than the segment "
                            f"({T:.2f} s): turn in a hover before it")
        return YawTurn(self.psi, self.psi + d, T_turn)

    def _add(self, piece: Piece, seg: LineSection, i: int, kind: str, name: str, check_key: str,
             smooth_entry: bool = True) -> None:
        fence_key = _FENCE_KEYS.get(kind, check_key)
        self.built.append(_Built(piece, kind, name, i, seg.line, smooth_entry, seg.key_path(check_key),
                                 seg.line_of(check_key), seg.key_path(fence_key), seg.line_of(fence_key)))
        end = piece.state_at(piece.duration_s)
        self.p = end[0]
        moving = any(np.linalg.norm(d) > 1e-9 for d in end[1:])
        self.moving = end if moving else None

    def _speed_limit(self, seg: LineSection, key: str, cap: float, cap_name: str) -> float:
        if not seg.has(key):
            _mark_used(seg, key)
            return cap
        v = seg.float(key, lo=0.0, lo_open=True)
        if v > cap:
            raise seg.error(key, f"{v} exceeds limits.{cap_name} ({cap})")
        return v

    def _takeoff(self, seg, i, name):
        up = seg.float("up_m")
        climb = self._speed_limit(seg, "max_climb_m_s", self.limits.max_climb_m_s, "max_climb_m_s")
        if up <= self.p[2] + 1e-6:
            raise seg.error("up_m", f"must be above the altitude at the segment start ({self.p[2]:.3f} m)")
        p1 = np.array([self.p[0], self.p[1], up])
        speed = LIMIT_MARGIN * min(climb, self.limits.max_speed_m_s)
        T = Line.min_duration_s(up - self.p[2], speed, LIMIT_MARGIN * self.limits.max_accel_m_s2)
        self._add(Line(self.p.copy(), p1, T), seg, i, "takeoff", name, "max_climb_m_s")

    def _land(self, seg, i, name):
        up = seg.float("up_m", float(self.start[2]))
        descent = self._speed_limit(seg, "max_descent_m_s", self.limits.max_descent_m_s, "max_descent_m_s")
        if up >= self.p[2] - 1e-6:
            raise seg.error("up_m", f"must be below the altitude at the segment start ({self.p[2]:.3f} m)")
        p1 = np.array([self.p[0], self.p[1], up])
        speed = LIMIT_MARGIN * min(descent, self.limits.max_speed_m_s)
        T = Line.min_duration_s(self.p[2] - up, speed, LIMIT_MARGIN * self.limits.max_accel_m_s2)
        self._add(Line(self.p.copy(), p1, T), seg, i, "land", name, "max_descent_m_s")

    def _hover(self, seg, i, name):
        T = seg.float("duration_s", lo=0.0, lo_open=True)
        self._add(Hold(self.p.copy(), T), seg, i, "hover", name, "duration_s")

    def _rate(self, seg, radius_m: float) -> tuple[float, str]:
        has_rate, has_speed = seg.has("rate_rad_s"), seg.has("speed_m_s")
        if has_rate == has_speed:
            raise seg.error("rate_rad_s", "give exactly one of rate_rad_s, speed_m_s (horizontal speed)")
        if has_rate:
            return seg.float("rate_rad_s", lo=0.0, lo_open=True), "rate_rad_s"
        return seg.float("speed_m_s", lo=0.0, lo_open=True) / radius_m, "speed_m_s"

    def _extent(self, seg) -> tuple[str, float]:
        has_turns, has_dur = seg.has("turns"), seg.has("duration_s")
        if has_turns == has_dur:
            raise seg.error("turns", "give exactly one of turns, duration_s")
        if has_turns:
            return "turns", seg.float("turns", lo=0.0, lo_open=True)
        return "duration_s", seg.float("duration_s", lo=0.0, lo_open=True)

    def _phase_piece(self, seg, curve, w: float, extent: tuple[str, float], peak_speed_m_s: float) -> PhaseRamp:
        # default ramp: tangential acceleration during the ramp at most half the limit, >= 1 s
        default_ramp = max(1.0, peak_speed_m_s * R1_PEAK / (0.5 * self.limits.max_accel_m_s2))
        ramp = seg.float("ramp_s", default_ramp, lo=0.0, lo_open=True)
        key, value = extent
        if key == "turns":
            T = 2.0 * math.pi * value / w + ramp
            if 2.0 * math.pi * value / w < ramp:
                raise seg.error("turns", f"{value} turns take {2 * math.pi * value / w:.2f} s at this rate, "
                                f"less than ramp_s = {ramp:.2f} s: fly more turns or set a shorter ramp_s")
        else:
            T = value
            if T < 2.0 * ramp:
                raise seg.error("duration_s", f"{T} s is shorter than the two rate ramps "
                                f"(2 x ramp_s = {2 * ramp:.2f} s)")
        return PhaseCurve(curve, PhaseRamp(w, ramp, T))

    def _circle(self, seg, i, name, kind="circle"):
        R = seg.float("radius_m", lo=0.0, lo_open=True)
        w, rate_key = self._rate(seg, R)
        climb = seg.float("climb_m_s") if kind == "helix" else 0.0
        sigma = 1.0 if seg.str("direction", "cw", choices=("cw", "ccw")) == "ccw" else -1.0
        if kind == "helix" and seg.str("start", "smooth", choices=("smooth", "paper")) == "paper":
            for k in ("ramp_s", "center_bearing_deg"):
                if seg.has(k):
                    raise seg.error(k, "not used with start: paper (Eq. (26) as printed: center R north of "
                                    "the start point, no ramp)")
            key, value = self._extent(seg)
            T = value if key == "duration_s" else 2.0 * math.pi * value / w
            piece = PaperHelix(self.p.copy(), R, w, climb, -sigma, T)
            self._add(piece, seg, i, kind, name, rate_key, smooth_entry=False)
            return
        u_center = _bearing_unit(seg.float("center_bearing_deg", 0.0))
        center = self.p + R * u_center
        curve = CircleCurve(center, R, -u_center[:2], sigma, climb / w)
        piece = self._phase_piece(seg, curve, w, self._extent(seg), math.hypot(R * w, climb))
        self._add(piece, seg, i, kind, name, rate_key)

    def _helix(self, seg, i, name):
        self._circle(seg, i, name, kind="helix")

    def _lemniscate(self, seg, i, name):
        L = seg.float("length_m", lo=0.0, lo_open=True)
        W = seg.float("width_m", lo=0.0)
        w = seg.float("rate_rad_s", lo=0.0, lo_open=True)
        e_axis = _bearing_unit(seg.float("axis_bearing_deg", 0.0))
        e_left = np.array([-e_axis[1], e_axis[0], 0.0])  # +90 deg about up (paper frame)
        curve = LemniscateCurve(self.p.copy(), L, W, e_axis, e_left)
        peak = w * math.hypot(0.5 * L, W)  # |c'| is largest at the crossing point
        piece = self._phase_piece(seg, curve, w, self._extent(seg), peak)
        self._add(piece, seg, i, "lemniscate", name, "rate_rad_s")

    def _waypoints(self, seg, i, name):
        items = seg.list("points")
        if len(items) == 0:
            raise seg.error("points", "needs at least one point")
        pts = [self.p.copy()]
        for k in range(len(items)):
            ps = seg.item_section(items, k, "points")
            p = _position(ps, self.axes)
            a1, a2 = self.axes.first, self.axes.second
            bad = self.fence.first_outside(_ned(p))
            if bad is not None:
                raise ps.error(a1, f"waypoint ({a1[:-2]} {p[0]:g}, {a2[:-2]} {-p[1]:g}, up {p[2]:g}) m is "
                               f"outside the geofence {_fence_text(self.fence, self.axes)}")
            gap = float(np.linalg.norm(p - pts[-1]))
            if gap < MIN_WAYPOINT_GAP_M:
                raise ps.error(a1, f"waypoint is {gap:.3f} m from the previous point "
                               f"(at least {MIN_WAYPOINT_GAP_M} m apart)")
            pts.append(p)
        vmax = self._speed_limit(seg, "max_speed_m_s", self.limits.max_speed_m_s, "max_speed_m_s")
        amax = self._speed_limit(seg, "max_accel_m_s2", self.limits.max_accel_m_s2, "max_accel_m_s2")
        P = np.array(pts)
        spline = MinSnapSpline(P, MinSnapSpline.initial_times_s(P, vmax, amax))
        _time_scale(spline, vmax, amax, self.limits.max_climb_m_s, self.limits.max_descent_m_s)
        self._add(spline, seg, i, "waypoints", name, "max_speed_m_s")

    def _brake(self, seg, i, name):
        """From the moving end of a paper helix to rest, matching (p, v, a, j, s)."""
        prev = self.built[-1]
        start = self.moving
        v0 = np.asarray(start[1])
        T = max(1.0, 2.0 * float(np.linalg.norm(v0)) / self.limits.max_accel_m_s2)
        for _ in range(60):
            end = (start[0] + 0.5 * T * v0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
            piece = Hermite9(start, end, T)
            if _peaks_within(piece, self.limits, max(float(np.linalg.norm(v0)), 0.0)):
                break
            T *= 1.15
        else:
            raise MissionError(self.path, prev.line, f"segments[{prev.file_index}]",
                               "cannot brake to rest within limits after this helix")
        self.built.append(_Built(piece, "brake", f"brake after {prev.name}", prev.file_index, prev.line,
                                 True, f"segments[{prev.file_index}]", prev.line,
                                 f"segments[{prev.file_index}]", prev.line, YawTurn(self.psi, self.psi, 1.0),
                                 f"segments[{prev.file_index}]", prev.line))
        self.p = end[0]
        self.moving = None


def _fence_text(f: Geofence, axes: Axes) -> str:
    parts = []
    for ax, word in (("north", axes.first[:-2]), ("east", axes.second[:-2]), ("up", "up")):
        lo, hi = getattr(f, f"{ax}_min_m"), getattr(f, f"{ax}_max_m")
        parts.append(f"{word} [{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]")
    return "(" + ", ".join(parts) + " m)"


def _kinematic_peaks(piece: Piece, n: int | None = None) -> tuple[float, float, float, float]:
    """Sampled (speed, |accel|, climb rate, descent rate) peaks of a piece."""
    n = n or max(257, int(math.ceil(piece.duration_s / CHECK_DT_S)) + 1)
    _, v, a, _, _ = piece.derivs(np.linspace(0.0, piece.duration_s, n))
    return (float(np.max(np.linalg.norm(v, axis=1))), float(np.max(np.linalg.norm(a, axis=1))),
            float(max(0.0, np.max(v[:, 2]))), float(max(0.0, -np.min(v[:, 2]))))


def _peaks_within(piece: Piece, lim: Limits, speed_allow: float) -> bool:
    v, a, up, down = _kinematic_peaks(piece)
    return (v <= max(lim.max_speed_m_s, speed_allow) and a <= lim.max_accel_m_s2
            and up <= max(lim.max_climb_m_s, speed_allow) and down <= max(lim.max_descent_m_s, speed_allow))


def _time_scale(spline: MinSnapSpline, vmax: float, amax: float, climb: float, descent: float) -> None:
    """Scale all piece times so that the most binding limit is met at LIMIT_MARGIN of itself."""
    knots = spline.knots_s()
    tau = np.concatenate([k0 + np.linspace(0.0, 1.0, 401) * T for k0, T in zip(knots[:-1], spline.times_s)])
    _, v, a, _, _ = spline.derivs(tau)
    ratios = [np.max(np.linalg.norm(v, axis=1)) / (LIMIT_MARGIN * vmax),
              math.sqrt(np.max(np.linalg.norm(a, axis=1)) / (LIMIT_MARGIN * amax)),
              max(0.0, np.max(v[:, 2])) / (LIMIT_MARGIN * climb),
              max(0.0, -np.min(v[:, 2])) / (LIMIT_MARGIN * descent)]
    spline.scale *= max(ratios)


# ----------------------------------------------------------------------------------------------
# validation of the built trajectory

def _linspace_chunks(stop: float, n: int, chunk: int | None = None):
    """np.linspace(0, stop, n) as (first index, samples) pieces of at most ``chunk`` samples: the same
    numbers, without holding them all (validation memory does not grow with the mission)."""
    chunk = chunk or CHECK_CHUNK
    step = (stop - 0.0) / (n - 1)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        tau = np.arange(a, b, dtype=float) * step + 0.0
        if b == n:
            tau[-1] = stop
        yield a, tau


class _Peak:
    """Running maximum and where it was (the first index of the largest value), over chunks."""

    def __init__(self):
        self.value, self.index = -math.inf, -1

    def add(self, values: np.ndarray, first: int) -> None:
        k = int(np.argmax(values))
        if values[k] > self.value:
            self.value, self.index = float(values[k]), first + k


def _validate(path: str, built: list[_Built], traj: MissionTrajectory, lim: Limits, fence: Geofence,
              params: VehicleParams, axes: Axes) -> None:
    for b, t0 in zip(built, traj.t_starts_s):
        _validate_piece(path, b, float(t0), lim, fence, axes)
    _validate_flatness(path, built, traj, lim, params)


def _validate_piece(path: str, b: "_Built", t0: float, lim: Limits, fence: Geofence, axes: Axes) -> None:
    """Heading rates, speed, acceleration, climb, descent and the geofence of one piece, sampled at
    CHECK_DT_S (at least 65 samples)."""
    tol = 1e-6
    n = max(65, int(math.ceil(b.piece.duration_s / CHECK_DT_S)) + 1)
    peaks = [_Peak() for _ in range(6)]
    for first, tau in _linspace_chunks(b.piece.duration_s, n):
        _, r, rd = b.yaw.yaw(tau)
        peaks[0].add(np.abs(r), first)
        peaks[1].add(np.abs(rd), first)
    for (values, cap, what, unit, cap_name) in ((peaks[0], lim.max_yaw_rate_deg_s, "yaw rate", "deg/s",
                                                 "max_yaw_rate_deg_s"),
                                                (peaks[1], lim.max_yaw_accel_deg_s2, "yaw acceleration",
                                                 "deg/s^2", "max_yaw_accel_deg_s2")):
        if math.degrees(values.value) > cap * (1.0 + tol) + tol:
            raise MissionError(path, b.yaw_line, b.yaw_key,
                               f"infeasible {what}: {math.degrees(values.value):.1f} {unit} at t = "
                               f"{t0 + _sample(b.piece.duration_s, n, values.index):.2f} s exceeds "
                               f"limits.{cap_name} = {cap:g} {unit}")
    outside = None
    for first, tau in _linspace_chunks(b.piece.duration_s, n):
        p, v, a, _, _ = b.piece.derivs(tau)
        peaks[2].add(np.linalg.norm(v, axis=1), first)
        peaks[3].add(np.linalg.norm(a, axis=1), first)
        peaks[4].add(v[:, 2], first)
        peaks[5].add(-v[:, 2], first)
        bad = fence.first_outside(_ned(p)) if outside is None else None
        if bad is not None:
            outside = (first + bad, p[bad].copy())
    checks = (
        (peaks[2], lim.max_speed_m_s, "speed", "m/s", "limits.max_speed_m_s"),
        (peaks[3], lim.max_accel_m_s2, "acceleration", "m/s^2", "limits.max_accel_m_s2"),
        (peaks[4], lim.max_climb_m_s, "climb rate", "m/s", "limits.max_climb_m_s"),
        (peaks[5], lim.max_descent_m_s, "descent rate", "m/s", "limits.max_descent_m_s"),
    )
    for values, cap, what, unit, cap_name in checks:
        if values.value > cap * (1.0 + tol) + tol:
            raise MissionError(path, b.check_line, b.check_key,
                               f"infeasible {what}: {values.value:.3f} {unit} at t = "
                               f"{t0 + _sample(b.piece.duration_s, n, values.index):.2f} s "
                               f"exceeds {cap_name} = {cap:g} {unit}")
    if outside is not None:
        k, q = outside
        raise MissionError(path, b.fence_line, b.fence_key,
                           f"leaves the geofence {_fence_text(fence, axes)} at t = "
                           f"{t0 + _sample(b.piece.duration_s, n, k):.2f} s "
                           f"({axes.first[:-2]} {q[0]:.2f}, {axes.second[:-2]} {-q[1]:.2f}, up {q[2]:.2f} m)")


def _sample(stop: float, n: int, k: int) -> float:
    """Sample k of np.linspace(0, stop, n) (as ``_linspace_chunks`` computes it)."""
    return stop if k == n - 1 else float(np.float64(k) * ((stop - 0.0) / (n - 1)) + 0.0)


def _validate_flatness(path: str, built: list["_Built"], traj: MissionTrajectory, lim: Limits,
                       params: VehicleParams) -> None:
    """Tilt and rotor inputs of the flatness reference over the whole mission, sampled at CHECK_DT_S
    a chunk at a time (one derivative evaluation per sample serves both)."""
    n = max(2, int(math.ceil(traj.duration_s / CHECK_DT_S)) + 1)
    g = params.gravity_m_s2
    prm = params.as_array()
    winv = np.ascontiguousarray(np.linalg.inv(params.allocation_paper()))
    tilt, low_thrust, hi, lo = _Peak(), _Peak(), _Peak(), _Peak()
    undefined = False
    for first, t in _linspace_chunks(traj.duration_s, n):
        D = np.ascontiguousarray(derivative_table(traj, t))
        thrust = D[:, 6:9] + np.array([0.0, 0.0, g])
        tilt.add(np.degrees(np.arctan2(np.linalg.norm(thrust[:, :2], axis=1), thrust[:, 2])), first)
        low_thrust.add(-thrust[:, 2], first)
        xd = np.zeros((len(D), 12))
        ud = np.empty((len(D), 4))
        undefined |= _flat_table(D, prm, winv, xd, ud) > 0
        hi.add(np.max(ud, axis=1), first)
        lo.add(-np.min(ud, axis=1), first)

    def blame(k: int, message: str) -> MissionError:
        tk = _sample(traj.duration_s, n, k)
        seg = int(np.clip(np.searchsorted(traj.t_starts_s, tk, side="right") - 1, 0, len(built) - 1))
        return MissionError(path, built[seg].check_line, built[seg].check_key, message)

    def at(k: int) -> str:
        return f"{_sample(traj.duration_s, n, k):.2f}"

    if tilt.value > lim.max_tilt_deg + 1e-9:
        raise blame(tilt.index, f"needs a tilt of {tilt.value:.1f} deg at t = {at(tilt.index)} s, beyond "
                                f"limits.max_tilt_deg = {lim.max_tilt_deg:g}")
    if undefined:
        raise blame(low_thrust.index, "no flatness reference: flatness reference: thrust direction undefined "
                                      "(free fall or horizontal thrust)")
    if hi.value > params.u_max:
        raise blame(hi.index, f"needs rotor input u = {hi.value:.2f} > u_max = {params.u_max:g} at t = "
                              f"{at(hi.index)} s (climb, turn or tilt too aggressive for the vehicle)")
    if -lo.value < params.u_min:
        raise blame(lo.index, f"needs rotor input u = {-lo.value:.2f} < u_min = {params.u_min:g} at t = "
                              f"{at(lo.index)} s (descent or turn too aggressive for the vehicle)")


# ----------------------------------------------------------------------------------------------

def load_mission(path: str | Path, params: VehicleParams | None = None,
                 geofence_override: Geofence | None = None) -> Mission:
    """Read, build and validate a mission file; raise ``MissionError`` (``file:line: key: message``)."""
    path = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise MissionError(path, 0, "(file)", f"cannot read: {exc.strerror}") from exc
    return mission_from_text(text, path, params, geofence_override)


def mission_from_text(text: str, path: str, params: VehicleParams | None = None,
                      geofence_override: Geofence | None = None) -> Mission:
    """As ``load_mission``, from text; ``path`` names the source in errors."""
    params = params or VehicleParams.load()
    top = LineSection(load_with_lines(text, path), path)
    name = top.str("name")
    description = top.str("description", "")
    frame = top.str("frame", "relative", choices=FRAMES)
    axes = AXES[frame]
    if top.has("start") and frame == "relative":
        raise top.error("start", "not used with frame: relative (the mission starts where the vehicle is, "
                        "heading as it heads); frame: local takes a start point")
    start = _position(top.section("start"), axes) if top.has("start") else np.zeros(3)
    if not top.has("start"):
        _mark_used(top, "start")
    limits = _limits(top.section("limits"), params)
    fence = _geofence(top.section("geofence"), axes)
    if geofence_override is not None:
        fence = geofence_override
    items = top.list("segments")
    top.finish()
    if fence.first_outside(_ned(start)) is not None:
        raise top.error("start", f"start point is outside the geofence {_fence_text(fence, axes)}")
    if len(items) == 0:
        raise top.error("segments", "needs at least one segment")
    builder = _Builder(path, params, limits, fence, start, axes)
    for i in range(len(items)):
        builder.segment(top.item_section(items, i, "segments"), i)
    built = builder.built
    starts = np.concatenate([[0.0], np.cumsum([b.piece.duration_s for b in built])])
    traj = MissionTrajectory([b.piece for b in built], starts[:-1], ends_at_rest=builder.moving is None,
                             yaws=[b.yaw for b in built])
    _validate(path, built, traj, limits, fence, params, axes)
    segments = []
    for k, b in enumerate(built):
        p0 = b.piece.state_at(0.0)[0]
        p1 = b.piece.state_at(b.piece.duration_s)[0]
        segments.append(MissionSegment(k, b.file_index, b.type, b.name, b.line, float(starts[k]),
                                       float(starts[k + 1]), _ned(p0), _ned(p1), b.smooth_entry))
    return Mission(name, path, description, _ned(start), limits, fence, segments, traj.ends_at_rest, traj, frame)


__all__ = ["Mission", "MissionSegment", "MissionTrajectory", "Geofence", "Limits", "MissionError",
           "load_mission", "mission_from_text", "SEGMENT_TYPES"]
