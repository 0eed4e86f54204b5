"""``econav keygen``: an Ed25519 key pair for signing policy files (PEM files)."""

from __future__ import annotations

import argparse

HELP = "make an Ed25519 key pair to sign policies (export --sign-key) and verify them (--trusted-key)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="KEY.pem", help="private key to write (mode 0600)")
    p.add_argument("--pub", metavar="PUB.pem", help="public key to write (default: KEY.pub.pem)")


def run(args: argparse.Namespace) -> int:
    from econav.export.signing import write_key_pair

    priv, pub, fingerprint = write_key_pair(args.out, args.pub)
    print(f"wrote {priv} (private: keep it off the robot) and {pub} (public), key {fingerprint}")
    print(f"  sign:   econav export CHECKPOINT --out POLICY.onnx --sign-key {priv}")
    print(f"  verify: econav validate POLICY.onnx --trusted-key {pub}")
    return 0
