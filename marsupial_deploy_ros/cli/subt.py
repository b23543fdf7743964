"""`marsupial-deploy subt-recordings | frontier-counts | subt-compare`: the SubT Alpha pipeline.

subt-recordings  survey scan + waypoints -> simulated LiDAR bag -> frontier values -> DecisionPoint
                 recordings + companion scenarios (docs/subt.md)
frontier-counts  any raw LiDAR rosbag2 (PointCloud2 + Odometry per carrier) -> DecisionPoint recording
subt-compare     the thesis's chapter 3 / chapter 4 comparisons on the recordings; tables + map PNG
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.cli._common import (
    as_options,
    check_iteration_counts,
    check_trial_counts,
    checked,
    option_names,
    path_text,
    seed,
)

# These accept inf (unlike evaluate's pos_float) and quote the text in their messages, as before.
_positive = checked(float, lambda v: v > 0, "> 0", show_text=True)
_nonneg = checked(float, lambda v: v >= 0, ">= 0", show_text=True)
_count = checked(int, lambda v: v >= 1, ">= 1", show_text=True)


# The frontier rule's and map's fields as their errors name them, and the options the user typed.
FRONTIER_OPTIONS = {
    "frontier.radius": "--radius",
    "radius": "--radius",
    "frontier.above/below": "--above/--below",
    "counter-resolution": "--counter-resolution",
}


def _frontier_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--radius", type=_positive, default=10.0, help="value radius around the robot (m; thesis 10)"
    )
    p.add_argument(
        "--above", type=_nonneg, default=1.0, help="count frontiers more than this above the robot (m)"
    )
    p.add_argument("--below", type=_nonneg, default=0.1, help="... or more than this below it (m)")
    p.add_argument("--counter-resolution", type=_positive, default=0.5, help="frontier map voxel size (m)")


def register(subparsers: Any) -> None:
    from marsupial_deploy_ros.planning.conflicts import MAX_POINTS

    rays, reach = 1 << 20, 1000  # subt.lidar.MAX_RAYS, MAX_RANGE (a test checks; no numpy import here)
    p = subparsers.add_parser(
        "subt-recordings",
        help="regenerate the SubT Alpha decision-point recordings from the DARPA survey scan",
        description=(
            "Voxel grid of the scan, carrier paths through the waypoints, simulated LiDAR written as a raw "
            "PointCloud2/Odometry MCAP, frontier counts from it, and DecisionPoint recordings: one per "
            "carrier (a point every --spacing m) and a team one (a point every --interval s, --stages "
            "stages, overlaps within --conflict-radius), each with a companion scenario YAML."
        ),
    )
    p.add_argument(
        "--scan", type=path_text, required=True, help="survey scan (.pcd, .pcd.zip, .npy or x y z text)"
    )
    p.add_argument(
        "--waypoints",
        type=path_text,
        required=True,
        help="DARPA artifact YAML (artifacts: [{type, position}])",
    )
    p.add_argument("--out", type=path_text, required=True, help="directory for the recordings (.mcap)")
    p.add_argument(
        "--scenario-dir", type=path_text, help="directory for the companion scenarios (default: --out)"
    )
    p.add_argument(
        "--raw-bag",
        type=path_text,
        help="where to keep the raw LiDAR MCAP (default: a temporary file, deleted)",
    )
    p.add_argument(
        "--z-max", type=float, default=-4.0, help="keep waypoints below this z (Alpha lower floor)"
    )
    p.add_argument("--all-waypoints", action="store_true", help="keep every waypoint (ignore --z-max)")
    p.add_argument("--start", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"), help="start x y")
    p.add_argument(
        "--carriers",
        type=_count,
        default=3,
        help=f"number of carriers (ids r1, r2, ...); carriers x --stages at most {MAX_POINTS}",
    )
    p.add_argument("--speed", type=_positive, default=0.15, help="carrier speed (m/s)")
    p.add_argument("--stagger", type=_nonneg, default=150.0, help="start offset between carriers (s)")
    p.add_argument("--resolution", type=_positive, default=0.25, help="scan voxel size (m)")
    p.add_argument("--scan-spacing", type=_positive, default=1.25, help="metres between simulated scans")
    p.add_argument("--spacing", type=_positive, default=2.5, help="one-carrier decision spacing (m)")
    p.add_argument("--interval", type=_positive, default=100.0, help="team decision interval (s)")
    p.add_argument(
        "--stages", type=_count, default=19, help=f"team stages (x --carriers at most {MAX_POINTS})"
    )
    p.add_argument("--conflict-radius", type=_positive, default=30.0, help="team overlap radius (m)")
    p.add_argument(
        "--channels",
        type=_count,
        default=32,
        help=f"LiDAR channels over +-30 degrees (x --horizontal at most {rays} rays per scan)",
    )
    p.add_argument("--horizontal", type=_count, default=360, help="LiDAR azimuths per revolution")
    p.add_argument("--max-range", type=_positive, default=20.0, help=f"LiDAR range (m; at most {reach})")
    p.add_argument("--seed", type=seed, default=0, help="seed (waypoint orders of carriers 3+)")
    p.add_argument("--prefix", default="subt_alpha", help="file name prefix")
    _frontier_options(p)
    p.set_defaults(func=run_recordings)

    q = subparsers.add_parser(
        "frontier-counts",
        help="frontier-count decision points from a raw LiDAR rosbag2 (PointCloud2 + Odometry)",
        description=(
            "Builds each carrier's map from its own scans (ray-crossed cells free, return cells "
            "occupied, the rest unknown) and writes a DecisionPoint recording whose value is the thesis's "
            "frontier count. Give one --cloud-topic and one --odom-topic per carrier (same order). One "
            "carrier: a point every --spacing m of odometry path; several (or --interval): a point every "
            "--interval s of mission time, invalid before a carrier's first scan and after its last."
        ),
    )
    q.add_argument(
        "bag",
        type=path_text,
        metavar="BAG",
        help="rosbag2 directory, .mcap or .db3 (ROS 1 bags: convert with rosbags)",
    )
    q.add_argument("--cloud-topic", action="append", required=True, help="sensor_msgs/PointCloud2 topic")
    q.add_argument("--odom-topic", action="append", required=True, help="nav_msgs/Odometry topic")
    q.add_argument("--carrier-id", action="append", help="carrier id per pair (default r1, r2, ...)")
    q.add_argument("--out", type=path_text, required=True, help="DecisionPoint recording to write (.mcap)")
    q.add_argument("--scenario", type=path_text, help="also write a companion scenario YAML here")
    q.add_argument("--passengers", type=_count, default=3, help="passengers per carrier (scenario, messages)")
    q.add_argument("--sensor-height", type=float, default=0.6, help="sensor above the odometry pose (m)")
    q.add_argument(
        "--max-range", type=_positive, default=20.0, help=f"LiDAR range (m; sizes the map; at most {reach})"
    )
    q.add_argument("--spacing", type=_positive, default=2.5, help="decision spacing along the path (m)")
    q.add_argument("--interval", type=_positive, help="decision interval of mission time (s)")
    q.add_argument(
        "--stages",
        type=_count,
        default=19,
        help=f"stages in --interval mode (x carriers at most {MAX_POINTS})",
    )
    q.add_argument("--start-ns", type=int, help="mission clock start (default: the first scan)")
    q.add_argument("--conflict-radius", type=_positive, help="scenario overlap radius (m)")
    _frontier_options(q)
    q.set_defaults(func=run_frontier_counts)

    from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS

    r = subparsers.add_parser(
        "subt-compare",
        help="rerun the thesis's SubT comparisons (chapter 3 and 4) on the SubT recordings",
        description=(
            "Chapter 3: one carrier, SSAP with Poisson / CMP / histogram / transferred priors vs the "
            "partition baselines, as % of the oracle. Chapter 4: three carriers, mcts_ssap, ssap, "
            "mcts_random, random (and closed-loop planners if given) on the team recording and "
            "launch-schedule variants."
        ),
    )
    r.add_argument(
        "--data",
        type=path_text,
        help="directory with the subt_alpha_*.mcap recordings (default: shipped data)",
    )
    r.add_argument(
        "--out",
        type=path_text,
        default="out/subt",
        help="directory for tables (Markdown, JSON) and the map PNG",
    )
    r.add_argument(
        "--scan",
        type=path_text,
        help="survey scan for the map background (default: ../shared/subt if present)",
    )
    r.add_argument("--passengers", type=_count, nargs="+", default=[1, 2, 3, 4, 5], help="chapter 3 R values")
    r.add_argument("--team-passengers", type=_count, default=2, help="chapter 4 passengers per carrier")
    r.add_argument(
        "--variants", type=int, default=5, help="chapter 4 launch-schedule variants besides the base"
    )
    r.add_argument("--seeds", type=_count, default=5, help="seeds per stochastic planner per mission")
    r.add_argument(
        "--iterations",
        type=_count,
        default=2000,
        help=f"MCTS iterations per decision (2000; at most {MAX_ITERATIONS})",
    )
    r.add_argument("--extra", nargs="*", default=[], help="more chapter-4 planners (e.g. closed-loop ones)")
    r.add_argument("--seed", type=seed, default=0, help="base seed")
    r.set_defaults(func=run_compare)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_recordings(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.planning.conflicts import check_points

    check_points(args.carriers, args.stages, "--stages")  # the team recording's size, before the ids
    carriers = tuple(f"r{i + 1}" for i in range(args.carriers))
    # the checks name the config's fields (lidar.channels, scan_spacing, ...); the user typed the options
    names = {f"lidar.{f}": f"--{f.replace('_', '-')}" for f in ("horizontal", "channels", "max_range")}
    names["lidar.horizontal x lidar.channels"] = "--horizontal x --channels"
    names |= option_names(args, "resolution", "scan_spacing", "speed", "interval", "stages")
    names |= FRONTIER_OPTIONS | {"speed": "--speed/--stagger"}
    with as_options(names):
        from marsupial_deploy_ros.subt.counter import IntervalStages

        IntervalStages(args.interval, args.stages)  # the team schedule's rules, before any scan is cast
        return _recordings(args, carriers)


def _recordings(args: argparse.Namespace, carriers: tuple[str, ...]) -> int:
    from marsupial_deploy_ros.io.bags import check_replaceable
    from marsupial_deploy_ros.subt.frontiers import FrontierRule
    from marsupial_deploy_ros.subt.lidar import LidarModel
    from marsupial_deploy_ros.subt.pipeline import (
        PipelineConfig,
        overlap_summary,
        path_summary,
        run,
        stages_summary,
    )

    if args.raw_bag is not None:
        check_replaceable(Path(args.raw_bag))  # before the scan is read
    config = PipelineConfig(
        resolution=args.resolution,
        counter_resolution=args.counter_resolution,
        start=tuple(args.start),
        carriers=carriers,
        speed=args.speed,
        start_offsets=tuple(i * args.stagger for i in range(args.carriers)),
        scan_spacing=args.scan_spacing,
        lidar=LidarModel(horizontal=args.horizontal, channels=args.channels, max_range=args.max_range),
        rule=FrontierRule(radius=args.radius, above=args.above, below=args.below),
        spacing=args.spacing,
        interval=args.interval,
        stages=args.stages,
        conflict_radius=args.conflict_radius,
        seed=args.seed,
        waypoint_z_max=None if args.all_waypoints else args.z_max,
        prefix=args.prefix,
    )
    t = time.perf_counter()
    result = run(
        args.scan, args.waypoints, args.out, config, scenario_dir=args.scenario_dir, raw_bag=args.raw_bag
    )
    total = time.perf_counter() - t
    print(f"grid {result.grid_shape} from {args.scan}; waypoints {', '.join(result.waypoints)}")
    print(f"path lengths (m): {path_summary(result.paths)}")
    stages = stages_summary(result)
    print(f"one-carrier decision points: {stages['single']}; team valid stages: {stages['team_valid']}")
    sets, share = overlap_summary(result.team, args.conflict_radius)
    print(
        f"team overlaps ({args.conflict_radius:g} m rule): {sets} sets; "
        f"{share:.0f}% of cross-carrier point pairs"
    )
    for tr in result.tracks:
        single = result.singles[tr.carrier].values[0]
        print(
            f"  {tr.carrier}: {len(tr.values)} scans; decision values mean {single.mean():.1f}, "
            f"min {single.min():.0f}, max {single.max():.0f}"
        )
    print(
        "timings (s): "
        + ", ".join(f"{k} {v:.1f}" for k, v in result.timings.items())
        + f"; total {total:.1f}"
    )
    print(f"peak memory {_peak_mb():.0f} MB")
    for f in result.files:
        print(f"wrote {f}")
    if result.raw_bag is not None:
        print(f"raw LiDAR bag kept at {result.raw_bag}")
    return 0


def run_frontier_counts(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.io.bags import check_replaceable, write_decision_points
    from marsupial_deploy_ros.mission.config import check_carrier_id
    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.planning.conflicts import check_points
    from marsupial_deploy_ros.planning.errors import brief
    from marsupial_deploy_ros.planning.problem import MAX_STAGES
    from marsupial_deploy_ros.subt.bags import Stream
    from marsupial_deploy_ros.subt.counter import (
        IntervalStages,
        by_distance,
        by_interval,
        count_frontiers,
        decision_records,
    )
    from marsupial_deploy_ros.subt.errors import SubtError
    from marsupial_deploy_ros.subt.frontiers import FrontierRule
    from marsupial_deploy_ros.subt.lidar import check_range
    from marsupial_deploy_ros.subt.pipeline import histogram_spec, scenario_dict, write_scenario

    check_replaceable(Path(args.out))  # before the bag is read, not after the counting
    clouds, odoms = args.cloud_topic, args.odom_topic
    if len(clouds) != len(odoms):
        raise SubtError(f"--cloud-topic: {len(clouds)} given but {len(odoms)} --odom-topic") from None
    ids = args.carrier_id or [f"r{i + 1}" for i in range(len(clouds))]
    if len(ids) != len(clouds):
        raise SubtError(f"--carrier-id: {len(ids)} given for {len(clouds)} cloud/odom pairs") from None
    for carrier in ids:  # it names the recording's topics: the nodes' rule for a carrier id
        try:
            check_carrier_id(carrier, "--carrier-id")
        except MissionError as exc:
            raise SubtError(f"--carrier-id: {str(exc).partition(': ')[2]}") from None
    if args.passengers > MAX_STAGES:
        raise SubtError(f"--passengers: must be <= {MAX_STAGES}, got {brief(args.passengers)}") from None
    check_points(len(clouds), args.stages, "--stages")
    check_range(args.max_range, "--max-range")
    if args.interval is not None:
        with as_options({"interval": "--interval", "stages": "--stages"}):
            IntervalStages(args.interval, args.stages)  # before the bag is read
    streams = [Stream(c, cl, od) for c, cl, od in zip(ids, clouds, odoms, strict=True)]
    with as_options(FRONTIER_OPTIONS | {"sensor-height": "--sensor-height"}):
        tracks = count_frontiers(
            args.bag,
            streams,
            resolution=args.counter_resolution,
            rule=FrontierRule(args.radius, args.above, args.below),
            sensor_height=args.sensor_height,
            max_range=args.max_range,
        )
    if len(tracks) == 1 and args.interval is None:
        schedule = by_distance(tracks[0], args.spacing)
    else:
        schedule = by_interval(tracks, args.interval or 100.0, args.stages, args.start_ns)
    write_decision_points(args.out, decision_records(schedule, args.passengers))
    valid = schedule.valid.sum(axis=1).tolist()
    print(
        f"{len(tracks)} carrier(s), scans {[len(t.values) for t in tracks]}, "
        f"stages {schedule.values.shape[1]}"
    )
    print(f"valid stages per carrier {valid}; wrote {args.out}")
    if args.scenario:
        prior = histogram_spec(schedule.values[schedule.valid])
        comment = f"Frontier counts of {args.bag}; observations = {Path(args.out).name}."
        data = scenario_dict(
            schedule, Path(args.scenario).stem, args.passengers, prior, args.conflict_radius, comment
        )
        write_scenario(Path(args.scenario), data)
        print(f"wrote {args.scenario}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.planning.errors import brief
    from marsupial_deploy_ros.planning.problem import MAX_STAGES
    from marsupial_deploy_ros.subt.compare import CompareConfig, compare
    from marsupial_deploy_ros.subt.errors import SubtError

    check_iteration_counts(args, "iterations")
    check_trial_counts(args, "seeds", "variants")
    for option, counts in (("--passengers", args.passengers), ("--team-passengers", [args.team_passengers])):
        for count in counts:  # the core's limit on a passenger count (was: 10**30 run, exit 0)
            if count > MAX_STAGES:
                raise SubtError(f"{option}: must be <= {MAX_STAGES}, got {brief(count)}") from None
    config = CompareConfig(
        passengers=tuple(args.passengers),
        team_passengers=args.team_passengers,
        variants=args.variants,
        seeds=args.seeds,
        iterations=args.iterations,
        extra=tuple(args.extra),
        seed=args.seed,
    )
    t = time.perf_counter()
    with as_options({"algorithm": "--extra"}):  # the only planner names the user gives
        report = compare(args.data, args.out, config, scan=args.scan)
    print(report["markdown"])
    print(f"total {time.perf_counter() - t:.1f} s; wrote {', '.join(report['files'])}")
    Path(args.out, "subt_compare.json").write_text(json.dumps(report["tables"], indent=1))
    return 0
