"""``ipcc-sim closed-loop``: planners drive the ego in the family envs; metrics per family x planner."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs

HELP = "run closed-loop episodes (families x policies x seeds) and write metrics with 95% CIs"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from policies import PLANNERS  # names only: each planner imports on first use

    p.add_argument(
        "--scenario",
        required=True,
        help="family: merge, intersection, follow, a comma list of them, or 'all'",
    )
    p.add_argument(
        "--policy",
        required=True,
        help=f"planner: {', '.join(PLANNERS)}, a comma list of them, or 'all'",
    )
    p.add_argument("--episodes", type=int, required=True, help="episodes per (scenario, policy, seed)")
    p.add_argument("--seed", default="0", help="base seed, or a comma list of base seeds")
    p.add_argument(
        "--out",
        required=True,
        help="results JSON (summary + per-episode records), rewritten as episodes finish; "
        "if it exists, its episodes are kept and only the missing ones run",
    )
    p.add_argument("--video", help="also write the first episode as .gif or .mp4")
    p.add_argument("--predictor", default="cv", help="cv, ca or checkpoint:PATH (as in evaluate)")
    p.add_argument(
        "--interaction",
        choices=("none", "moderate", "contested"),
        default="none",
        help="interaction preset of the NPC drivers (docs/scenarios.md)",
    )
    p.add_argument(
        "--planner-config",
        help="JSON object (or a .json file) of sampling-planner settings to override, "
        "e.g. '{\"cross_scale\": 0.5}' (docs/closed_loop.md)",
    )
    p.add_argument("--max-steps", type=int, default=250, help="episode length limit [steps of 0.1 s]")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="where workers run")
    p.add_argument("--progress", action="store_true", help="print one line per finished episode")


def _names(value: str, all_names, what: str) -> list[str]:
    from ipcc_sim.errors import UserError

    names = list(all_names) if value == "all" else [v.strip() for v in value.split(",") if v.strip()]
    bad = [n for n in names if n not in all_names]
    if bad or not names:
        raise UserError(f"--{what}: unknown {bad or value!r}; choose from {list(all_names)} or 'all'")
    return names


def run(args: argparse.Namespace) -> int:
    import time

    from ipcc_sim.closed_loop import EpisodeSpec, run_episode, run_sweep, write_video
    from ipcc_sim.envs import FAMILY_ENV
    from ipcc_sim.errors import UserError
    from policies import PLANNERS

    check_outputs(args.out, args.video)
    start = time.perf_counter()
    families = _names(args.scenario, tuple(FAMILY_ENV), "scenario")
    planners = _names(args.policy, PLANNERS, "policy")
    try:
        seeds = [int(s) for s in str(args.seed).split(",")]
    except ValueError:
        raise UserError(
            f"--seed: expected an integer or a comma list of integers, got {args.seed!r}"
        ) from None
    from ipcc_sim.config import json_object_arg

    planner_config = json_object_arg(args.planner_config, "--planner-config", "planner config")
    if args.max_steps < 1:
        raise UserError("--max-steps must be >= 1")
    if args.video and not args.video.lower().endswith((".gif", ".mp4")):
        raise UserError(f"--video: {args.video} must end in .gif or .mp4")
    result = run_sweep(
        families, planners, seeds, args.episodes, workers=args.workers, backend=args.backend,
        predictor=args.predictor, max_steps=args.max_steps, progress=args.progress,
        interaction=args.interaction, out=args.out, planner_config=planner_config,
    )  # fmt: skip
    for key, row in result["summary"].items():
        c, pr, rc = row["collision"], row["progress_m"], row["route_completion"]
        print(
            f"{key:32s} n={c['n']:3d} collision {c['mean']:.3f} [{c['lo']:.3f}, {c['hi']:.3f}]  "
            f"progress {pr['mean']:6.1f} ± {pr['ci']:.1f} m  completion {rc['mean']:.2f} ± {rc['ci']:.2f}"
        )
    for key, row in result["paired"].items():
        c, pr = row["collisions"], row["progress_m"]
        print(
            f"{key:40s} n={row['n']:3d} collisions only-first {c['only_a']} only-second {c['only_b']} "
            f"(McNemar p={c['mcnemar_p']:.3f})  progress diff {pr['diff']:+.1f} "
            f"[{pr['diff_lo']:+.1f}, {pr['diff_hi']:+.1f}] m"
        )
    if args.video:
        video_start = time.perf_counter()
        frames: list = []
        run_episode(
            EpisodeSpec(
                families[0],
                planners[0],
                seeds[0],
                0,
                args.predictor,
                args.max_steps,
                args.interaction,
                planner_config,
            ),  # fmt: skip
            frames,
        )
        write_video(frames, args.video)
        print(f"wrote {args.video} ({len(frames)} frames) in {time.perf_counter() - video_start:.1f} s")
    print(f"wrote {args.out}: episodes {result['seconds']:.1f} s, {time.perf_counter() - start:.1f} s in all")
    return 0
