"""``econav export``: a training checkpoint -> an ONNX policy file with its metadata; or an
existing policy file re-stamped with this schema's content hash (``--restamp``)."""

from __future__ import annotations

import argparse

HELP = "export a checkpoint's Q-network to ONNX with the metadata the controller checks"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "checkpoint", nargs="?", metavar="CHECKPOINT", help="a checkpoint.pt written by econav train"
    )
    p.add_argument(
        "--restamp",
        metavar="OLD.onnx",
        help="instead of a checkpoint: a policy file (schema 1 or 2) to write again with the same graph "
        "and metadata and this schema's content hash (its old hash is checked first)",
    )
    p.add_argument("--out", required=True, metavar="FILE.onnx", help="policy file to write")
    p.add_argument(
        "--sign-key",
        metavar="KEY.pem",
        help="sign the content hash with this Ed25519 private key (PEM; econav keygen makes a pair)",
    )


def run(args: argparse.Namespace) -> int:
    from econav.errors import CommandError

    if not args.out.endswith(".onnx"):
        raise CommandError(f"--out {args.out}: a policy file's name ends in .onnx")
    if (args.checkpoint is None) == (args.restamp is None):
        raise CommandError("give a CHECKPOINT to export or --restamp OLD.onnx, not both or neither")
    if args.restamp is not None:
        from econav.export.restamp import restamp

        result = restamp(args.restamp, args.out, args.sign_key)
    else:
        from econav.export.onnx_export import export_checkpoint

        result = export_checkpoint(args.checkpoint, args.out, args.sign_key)
    m = result.metadata
    print(f"wrote {result.path} ({result.size_bytes} bytes), content hash {m.content_hash}")
    if m.signer:
        print(f"  signed by {m.signer}")
    trained = m.training["config"]
    algo = trained["algo"] if m.world is not None else trained["agent"].get("algo", "ad-dueling")
    steps = m.training["steps"]
    if m.world is None:
        kinds = ", ".join(m.training["config"].get("kinds", []))
        print(f"  {algo}, goal-conditioned, trained on worlds of {kinds}, {steps} steps")
        print(f"  check it with: econav validate {result.path}")
    else:
        print(f"  {algo} on {m.world.kind} (seed {m.world.seed}), {steps} steps")
        print(f"  start {m.world.start} -> goal {m.world.goal}; check it with: econav validate {result.path}")
    return 0
