"""``econav export``: a training checkpoint -> an ONNX policy file with its metadata."""

from __future__ import annotations

import argparse

HELP = "export a checkpoint's Q-network to ONNX with the metadata the controller checks"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="a checkpoint.pt written by econav train")
    p.add_argument("--out", required=True, metavar="FILE.onnx", help="policy file to write")


def run(args: argparse.Namespace) -> int:
    from econav.errors import CommandError
    from econav.export.onnx_export import export_checkpoint

    if not args.out.endswith(".onnx"):
        raise CommandError(f"--out {args.out}: a policy file's name ends in .onnx")
    result = export_checkpoint(args.checkpoint, args.out)
    m = result.metadata
    print(f"wrote {result.path} ({result.size_bytes} bytes), {m.content_hash}")
    algo, steps = m.training["config"]["algo"], m.training["steps"]
    print(f"  {algo} on {m.world.kind} (seed {m.world.seed}), {steps} steps")
    print(f"  start {m.world.start} -> goal {m.world.goal}; check it with: econav validate {result.path}")
    return 0
