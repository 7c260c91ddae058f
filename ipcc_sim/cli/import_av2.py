"""``ipcc-sim import-av2 AV2DIR --out DIR``: read AV2 scenario folders into an ipcc-sim dataset."""

from __future__ import annotations

import argparse

HELP = "import Argoverse 2 scenario folders as an ipcc-sim dataset (family av2, no labels, default sizes)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="AV2DIR", help="a scenario folder or a folder of them")
    parser.add_argument("--out", metavar="DIR", required=True, help="dataset directory to write")
    parser.add_argument(
        "--protocol",
        default="av2",
        help="protocol name (av2, interaction, nuscenes) or DT:H:F such as 0.1:10:30 "
        "(default av2: 50 history / 60 future steps at 10 Hz)",
    )
    parser.add_argument("--scenes-per-shard", type=int, default=1000, help="scenes per shard (default 1000)")


def parse_protocol(text: str):
    """A protocol name from ``PROTOCOLS`` or ``DT:H:F`` as a Protocol."""
    from ipcc_sim.core.scene import PROTOCOLS, Protocol
    from ipcc_sim.errors import UserError

    if text in PROTOCOLS:
        return PROTOCOLS[text]
    try:
        dt, h, f = text.split(":")
        return Protocol(dt=float(dt), history_steps=int(h), future_steps=int(f))
    except ValueError:
        raise UserError(f"--protocol must be one of {sorted(PROTOCOLS)} or DT:H:F, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import hashlib

    from ipcc_sim.data import DatasetWriter
    from ipcc_sim.data.av2 import import_av2
    from ipcc_sim.errors import UserError

    protocol = parse_protocol(args.protocol)
    if args.scenes_per_shard < 1:
        raise UserError(f"--scenes-per-shard must be >= 1, got {args.scenes_per_shard}")
    scenes = import_av2(args.src, protocol)  # everything is read and validated before writing
    # the identity names the source's scenarios, so a different AV2 folder never "resumes" this one
    ids = "\n".join(s.scenario_id for s in scenes).encode()
    config = {
        "source": "av2",
        "protocol": dataclasses.asdict(protocol),
        "num_scenarios": len(scenes),
        "scenario_ids_sha256": hashlib.sha256(ids).hexdigest(),
    }
    k = args.scenes_per_shard
    writer = DatasetWriter(
        args.out, config=config, family="av2", num_scenes=len(scenes), scenes_per_shard=k, base_seed=-1
    )
    for i in range(writer.num_shards):
        if not writer.shard_complete(i):
            writer.write_shard(i, scenes[i * k : (i + 1) * k])
    path = writer.finalize()
    print(f"imported {len(scenes)} scene(s) into {args.out} ({path.name} written)")
    return 0
