"""The whole SubT run: survey scan + waypoints -> raw LiDAR bag -> frontier values -> recordings.

    grid      VoxelGrid of the scan (0.25 m)
    paths     one path per carrier from the start through the waypoints (carrier 0 in file order,
              carrier 1 reversed, further carriers in seeded random orders)
    simulate  a scan every `scan_spacing` metres at `speed` m/s after each carrier's start offset,
              written as sensor_msgs/PointCloud2 + nav_msgs/Odometry (MCAP)
    count     counter.count_frontiers on that bag (the same code `frontier-counts` runs)
    write     per carrier a one-carrier recording (a point every 2.5 m) and one team recording
              (a point every 100 s, 19 stages, overlaps by the 30 m rule), each with a
              companion scenario YAML holding the same observations and positions.
Deterministic from the inputs and the seed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage

from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.subt.bags import Stream, cloud_message, odometry_message
from marsupial_deploy_ros.subt.counter import (
    MAX_STAMP_SECONDS,
    DecisionSchedule,
    ValueTrack,
    by_distance,
    by_interval,
    count_frontiers,
)
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import FrontierRule
from marsupial_deploy_ros.subt.grid import VoxelGrid, load_scan
from marsupial_deploy_ros.subt.lidar import LidarModel, RayCaster
from marsupial_deploy_ros.subt.paths import (
    build_floor_graph,
    load_waypoints,
    path_length,
    plan_path,
    resample,
)

# The most simulated scans per carrier (one every scan_spacing metres of its path): a scan every
# centimetre of a kilometre; a finer spacing is a typo that would cast rays for days.
MAX_SCANS = 100_000


def check_scans(paths: dict[str, np.ndarray], config: PipelineConfig) -> None:
    """Each carrier's scan count within MAX_SCANS and its last scan's stamp (start offset + path length /
    speed) within MAX_STAMP_SECONDS, before any ray is cast; else a SubtError naming the field."""
    for ci, (carrier, path) in enumerate(paths.items()):
        length = path_length(path)
        scans = length / config.scan_spacing + 1
        if not scans <= MAX_SCANS:
            raise SubtError(
                f"scan_spacing: {brief(config.scan_spacing)} m gives {scans:.3g} scans along {carrier}'s "
                f"{length:.0f} m path (limit {MAX_SCANS})"
            ) from None
        offset = config.start_offsets[ci] if ci < len(config.start_offsets) else 0.0
        end = offset + length / config.speed
        if not end <= MAX_STAMP_SECONDS:
            raise SubtError(
                f"speed: {carrier}'s last scan would be at {end:.3g} s (start offset {offset:.3g} s + "
                f"{length:.0f} m at {config.speed:.3g} m/s), beyond a message stamp's {MAX_STAMP_SECONDS} s"
            ) from None


_GROUND_TRUTH = (
    "DARPA Subterranean Challenge Urban Circuit ground truth (subtchallenge/systems_urban_ground_truth)"
)
# sha256 of the published files -> what they are; any other input is named by file and hash only
KNOWN_INPUTS = {
    "0608915fba61a77f014647710f91fb98c296a9adb3397894207e6737e57a6d20": (
        f"{_GROUND_TRUTH}: Alpha course lower-floor survey scan"
    ),
    "93aebc0f602cd2fa6b3687a27147c275561cd549447ae4725d5bdda511558da4": (
        f"{_GROUND_TRUTH}: Alpha course artifact positions (configuration 1)"
    ),
}


def provenance(scan: str | Path, waypoints: str | Path) -> str:
    """One line naming the actual inputs: file name, sha256 prefix and, when known, what they are."""
    import hashlib

    parts = []
    for role, path in (("scan", Path(scan)), ("waypoints", Path(waypoints))):
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        known = KNOWN_INPUTS.get(digest)
        parts.append(f"{role} {path.name} (sha256 {digest[:12]}" + (f"; {known})" if known else ")"))
    return "; ".join(parts)


@dataclass(frozen=True)
class PipelineConfig:
    """Every knob of the run (defaults = the shipped recordings)."""

    resolution: float = 0.25  # scan voxel grid (m)
    counter_resolution: float = 0.5  # frontier counter's map (m)
    clearance: float = 0.75  # free height the carrier needs above the floor (m)
    radius: float = 0.25  # carrier footprint radius (m)
    start: tuple[float, float] = (0.0, 0.0)  # x, y near the course entrance (DARPA frame origin)
    carriers: tuple[str, ...] = ("r1", "r2", "r3")
    speed: float = 0.15  # m/s; with the offsets below the team mission spans ~19 stages of 100 s
    start_offsets: tuple[float, ...] = (0.0, 150.0, 300.0)  # s, staggered starts
    scan_spacing: float = 1.25  # m between simulated scans
    sensor_height: float = 0.6  # LiDAR above the base (m)
    lidar: LidarModel = field(default_factory=LidarModel)
    rule: FrontierRule = field(default_factory=FrontierRule)
    spacing: float = 2.5  # one-carrier decision spacing (m), thesis chapter 3
    interval: float = 100.0  # team decision interval (s), thesis chapter 4
    stages: int = 19
    conflict_radius: float = 30.0
    passengers_single: int = 3
    passengers_team: int = 2
    seed: int = 0
    waypoint_z_max: float | None = -4.0
    prefix: str = "subt_alpha"
    close_walls: bool = True  # dilate the scan by one voxel so sparse walls stop rays


@dataclass
class PipelineResult:
    """What a run produced (paths, file names, timings)."""

    paths: dict[str, np.ndarray]
    tracks: list[ValueTrack]
    singles: dict[str, DecisionSchedule]
    team: DecisionSchedule
    files: list[Path]
    raw_bag: Path | None
    timings: dict[str, float]
    grid_shape: tuple[int, int, int]
    waypoints: list[str]


def carrier_orders(n_waypoints: int, carriers: int, seed: int) -> list[list[int]]:
    """Waypoint visiting order per carrier: file order, reversed, then seeded permutations."""
    rng = np.random.default_rng(seed)
    orders = [list(range(n_waypoints)), list(range(n_waypoints))[::-1]]
    while len(orders) < carriers:
        orders.append([int(i) for i in rng.permutation(n_waypoints)])
    return orders[:carriers]


def _yaws(poses: np.ndarray) -> np.ndarray:
    nxt = np.vstack([poses[1:], poses[-1:]]) - np.vstack([poses[:1], poses[:-1]])
    return np.arctan2(nxt[:, 1], nxt[:, 0])


def simulate_bag(
    grid: VoxelGrid, paths: dict[str, np.ndarray], config: PipelineConfig, bag: Path
) -> list[Stream]:
    """Ray-cast a scan every scan_spacing metres of each path and write the raw MCAP."""
    from marsupial_deploy_ros.io.bags import write_messages

    check_scans(paths, config)
    world = grid
    if config.close_walls:
        world = replace(grid, occupied=ndimage.binary_dilation(grid.occupied))
    caster = RayCaster(world)
    messages = []
    streams = []
    for ci, (carrier, path) in enumerate(paths.items()):
        poses, arc = resample(path, config.scan_spacing)
        yaws = _yaws(poses)
        offset = config.start_offsets[ci] if ci < len(config.start_offsets) else 0.0
        stream = Stream(carrier, f"/{carrier}/lidar/points", f"/{carrier}/odom")
        streams.append(stream)
        for pose, dist, yaw in zip(poses, arc, yaws, strict=True):
            stamp = round((offset + dist / config.speed) * 1e9) + 1
            sensor = pose + np.array([0.0, 0.0, config.sensor_height])
            local = caster.scan(config.lidar, sensor, float(yaw))
            odom = odometry_message(pose, float(yaw), stamp, "map", f"{carrier}/base_link")
            messages.append((stream.odom_topic, "nav_msgs/msg/Odometry", odom, stamp))
            cloud = cloud_message(local, stamp, f"{carrier}/lidar")
            messages.append((stream.cloud_topic, "sensor_msgs/msg/PointCloud2", cloud, stamp))
    write_messages(bag, messages)
    return streams


def plan_carrier_paths(
    grid: VoxelGrid, waypoints_path: str | Path, config: PipelineConfig
) -> tuple[dict[str, np.ndarray], list[str]]:
    """One shortest path per carrier through the waypoints in its order."""
    floor = build_floor_graph(grid, clearance=config.clearance, radius=config.radius)
    waypoints = load_waypoints(waypoints_path, config.waypoint_z_max)
    start = np.array([config.start[0], config.start[1], 0.0])
    orders = carrier_orders(len(waypoints), len(config.carriers), config.seed)
    paths = {}
    for carrier, order in zip(config.carriers, orders, strict=True):
        path, _ = plan_path(floor, start, [waypoints[i].position for i in order])
        paths[carrier] = path
    # how far each waypoint is from the floor cell it snapped to (a far one is off this floor)
    comp = int(floor.component[floor.nearest(start, xy_only=True)])
    pos = floor.positions()
    names = []
    for w in waypoints:
        snap = float(np.linalg.norm(pos[floor.nearest(w.position, component=comp)] - w.position))
        names.append(w.name if snap <= 3.0 else f"{w.name} (snapped {snap:.1f} m away)")
    return paths, names


def scenario_dict(
    schedule: DecisionSchedule,
    name: str,
    passengers: int,
    prior: dict,
    conflict_radius: float | None,
    comment: str,
) -> dict:
    """A planning scenario holding exactly the recording's observations, validity and positions."""
    data: dict = {
        "name": name,
        "carriers": list(schedule.carriers),
        "passengers": int(passengers),
        "stages": int(schedule.values.shape[1]),
        "prior": prior,
    }
    if conflict_radius is not None:
        data["conflict_radius"] = float(conflict_radius)
    data["positions"] = {
        c: [[round(float(v), 3) for v in p] for p in schedule.positions[ci]]
        for ci, c in enumerate(schedule.carriers)
    }
    data["observations"] = {
        c: [float(v) if ok else None for v, ok in zip(schedule.values[ci], schedule.valid[ci], strict=True)]
        for ci, c in enumerate(schedule.carriers)
    }
    data["valid"] = {c: [bool(v) for v in schedule.valid[ci]] for ci, c in enumerate(schedule.carriers)}
    return {"_comment": comment, **data}


def write_scenario(path: Path, data: dict) -> None:
    """YAML with the comment as a header line (not a field)."""
    comment = data.pop("_comment", "")
    text = "".join(f"# {line}\n" for line in comment.splitlines())
    text += yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, errors="surrogateescape")  # the comment may quote a non-UTF-8 path as its bytes


def histogram_spec(values: np.ndarray) -> dict:
    """Histogram prior spec of observed values (valid ones)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return {"family": "histogram", "values": [float(x) for x in v]}


def team_prior(singles: dict[str, np.ndarray]) -> dict:
    """Per carrier: the histogram of the *other* carriers' values (inter-robot transfer)."""
    if len(singles) == 1:
        return {c: histogram_spec(v) for c, v in singles.items()}
    return {c: histogram_spec(np.concatenate([v for o, v in singles.items() if o != c])) for c in singles}


def run(
    scan: str | Path,
    waypoints: str | Path,
    out: str | Path,
    config: PipelineConfig = PipelineConfig(),
    scenario_dir: str | Path | None = None,
    raw_bag: str | Path | None = None,
    keep_raw: bool = False,
) -> PipelineResult:
    """Run everything; recordings go to `out`, scenarios to `scenario_dir` (default: `out`). `out` is
    created after every check of the inputs (scan, grid, waypoints, paths, scan counts and stamps)."""
    import tempfile

    from marsupial_deploy_ros.io.bags import write_decision_points
    from marsupial_deploy_ros.subt.counter import decision_records

    if len(config.carriers) < 1:
        raise SubtError("carriers: need at least one carrier") from None
    if not config.speed > 0:
        raise SubtError(f"speed: must be > 0, got {config.speed}") from None
    timings: dict[str, float] = {}
    t = time.perf_counter()
    points = load_scan(scan)
    grid = VoxelGrid.from_points(points, config.resolution)
    timings["grid"] = time.perf_counter() - t
    t = time.perf_counter()
    paths, names = plan_carrier_paths(grid, waypoints, config)
    check_scans(paths, config)  # the last check of the inputs: a refused run leaves no `out` behind
    data_source = provenance(scan, waypoints)
    timings["paths"] = time.perf_counter() - t
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scen_dir = Path(scenario_dir) if scenario_dir is not None else out
    tmp = None
    if raw_bag is None:
        if keep_raw:
            bag = out / f"{config.prefix}_raw_lidar.mcap"
        else:
            tmp = tempfile.TemporaryDirectory(prefix="subt_raw_")
            bag = Path(tmp.name) / "raw_lidar.mcap"
    else:
        bag = Path(raw_bag)
    try:
        t = time.perf_counter()
        streams = simulate_bag(grid, paths, config, bag)
        timings["simulate"] = time.perf_counter() - t
        t = time.perf_counter()
        tracks = count_frontiers(
            bag,
            streams,
            resolution=config.counter_resolution,
            rule=config.rule,
            sensor_height=config.sensor_height,
            max_range=config.lidar.max_range,
        )
        timings["count"] = time.perf_counter() - t
    finally:
        if tmp is not None:
            tmp.cleanup()
    t = time.perf_counter()
    files: list[Path] = []
    singles = {tr.carrier: by_distance(tr, config.spacing) for tr in tracks}
    carriers = list(singles)
    for ci, carrier in enumerate(carriers):
        sched = singles[carrier]
        name = f"{config.prefix}_{carrier}"
        mcap = out / f"{name}.mcap"
        write_decision_points(mcap, decision_records(sched, config.passengers_single))
        files.append(mcap)
        source = carriers[(ci + 1) % len(carriers)] if len(carriers) > 1 else carrier
        prior = histogram_spec(singles[source].values[0])
        comment = (
            f"SubT Alpha, one carrier ({carrier}): a decision point every {config.spacing} m of its path; "
            f"observations = {mcap.name}.\n"
            f"Prior: histogram of carrier {source}'s recording (inter-robot transfer).\n"
            f"Data: {data_source}. Regenerate: marsupial-deploy subt-recordings (README.md, SubT section)."
        )
        path = scen_dir / f"{name}.yaml"
        write_scenario(path, scenario_dict(sched, name, config.passengers_single, prior, None, comment))
        files.append(path)
    team = by_interval(tracks, config.interval, config.stages, start_ns=0)
    name = f"{config.prefix}_team"
    mcap = out / f"{name}.mcap"
    write_decision_points(mcap, decision_records(team, config.passengers_team))
    files.append(mcap)
    prior = team_prior({c: s.values[0] for c, s in singles.items()})
    comment = (
        f"SubT Alpha, {len(carriers)} carriers with staggered starts: a decision point every "
        f"{config.interval:g} s of mission time, {config.stages} stages, overlaps by the "
        f"{config.conflict_radius:g} m rule; observations = {mcap.name}.\n"
        "Prior per carrier: histogram of the other carriers' one-carrier (2.5 m) recordings.\n"
        f"Data: {data_source}. Regenerate: marsupial-deploy subt-recordings (README.md, SubT section)."
    )
    path = scen_dir / f"{name}.yaml"
    write_scenario(
        path, scenario_dict(team, name, config.passengers_team, prior, config.conflict_radius, comment)
    )
    files.append(path)
    timings["write"] = time.perf_counter() - t
    return PipelineResult(
        paths=paths,
        tracks=tracks,
        singles=singles,
        team=team,
        files=files,
        raw_bag=bag if (keep_raw or raw_bag is not None) else None,
        timings=timings,
        grid_shape=grid.shape,
        waypoints=names,
    )


def path_summary(paths: dict[str, np.ndarray]) -> dict[str, float]:
    """Path length per carrier (m)."""
    return {c: round(path_length(p), 1) for c, p in paths.items()}


def stages_summary(result: PipelineResult) -> dict[str, Sequence[int]]:
    """Stage counts: one-carrier points per carrier and valid team stages per carrier."""
    return {
        "single": [int(s.values.shape[1]) for s in result.singles.values()],
        "team_valid": [int(v) for v in result.team.valid.sum(axis=1)],
    }


def overlap_summary(team: DecisionSchedule, radius: float) -> tuple[int, float]:
    """Overlap sets of the team mission and the share (%) of cross-carrier valid point pairs in conflict."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts

    conflicts = Conflicts.from_positions(team.positions, radius, team.valid)
    c, n = team.valid.shape
    valid = team.valid.reshape(-1)
    owner = np.repeat(np.arange(c), n)
    cross = (owner[:, None] != owner[None, :]) & valid[:, None] & valid[None, :]
    share = 100.0 * float(conflicts.adjacency[cross].mean()) if cross.any() else 0.0
    return len(conflicts.overlaps), share
