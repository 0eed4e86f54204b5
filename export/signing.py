"""Ed25519 signing of policy files: key pairs, private keys, and the signature fields.

A policy's signature signs :func:`econav.controller.policy.signed_message` of its content hash
(which covers the graph and every hashed metadata field) and goes in two fields outside the
hash: ``econav.signature`` ("ed25519:<base64>") and ``econav.signer`` (the fingerprint of the
public key, :func:`econav.controller.policy.key_fingerprint`). The robot verifies it with the
public key alone (:func:`econav.controller.policy.verify_signature`).

Keys are PEM files: the private key PKCS#8 unencrypted ("-----BEGIN PRIVATE KEY-----"), the
public key SubjectPublicKeyInfo ("-----BEGIN PUBLIC KEY-----"). ``econav keygen`` writes a
pair; OpenSSL writes the same formats::

    openssl genpkey -algorithm ed25519 -out policy-signing.pem
    openssl pkey -in policy-signing.pem -pubout -out policy-signing.pub.pem
"""

from __future__ import annotations

import base64
import errno
import json
import os
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
    load_pem_private_key,
)

from econav.controller.policy import (
    CONTENT_HASH,
    PREFIX,
    SIGNATURE,
    SIGNATURE_ALGORITHM,
    SIGNER,
    key_fingerprint,
    signed_message,
)
from econav.errors import PolicyError


def load_private_key(key: str | Path | Ed25519PrivateKey) -> Ed25519PrivateKey:
    """An Ed25519 private key from an unencrypted PEM file (or the key itself).

    Raises:
        PolicyError: unreadable, encrypted, not PEM, or not Ed25519 ("signature").
    """
    if isinstance(key, Ed25519PrivateKey):
        return key
    try:
        pem = Path(key).read_bytes()
    except OSError as e:
        raise PolicyError(f"signing key {key}: cannot read it ({e.strerror or e})", "signature") from None
    try:
        loaded = load_pem_private_key(pem, password=None)
    except TypeError:
        raise PolicyError(
            f"signing key {key} is encrypted; give an unencrypted PEM "
            f"(openssl pkey -in {key} -out PLAIN.pem)",
            "signature",
        ) from None
    except ValueError as e:
        raise PolicyError(f"signing key {key}: not a PEM private key ({e})", "signature") from None
    if not isinstance(loaded, Ed25519PrivateKey):
        raise PolicyError(
            f"signing key {key} is a {type(loaded).__name__}, not an Ed25519 private key", "signature"
        )
    return loaded


def sign_props(props: dict[str, str], key: str | Path | Ed25519PrivateKey) -> dict[str, str]:
    """The ``econav.signature`` and ``econav.signer`` entries signing the content hash of the
    stamped ``props`` (:func:`econav.controller.policy.stamp`)."""
    private = load_private_key(key)
    content_hash = json.loads(props[PREFIX + CONTENT_HASH])
    sig = private.sign(signed_message(content_hash))
    return {
        PREFIX + SIGNATURE: json.dumps(f"{SIGNATURE_ALGORITHM}:{base64.b64encode(sig).decode('ascii')}"),
        PREFIX + SIGNER: json.dumps(key_fingerprint(private.public_key())),
    }


def public_key_path(private_path: str | Path) -> Path:
    """Where a key pair's public half goes: KEY.pem -> KEY.pub.pem."""
    p = Path(private_path)
    return p.with_name(p.name.removesuffix(".pem") + ".pub.pem")


def write_key_pair(private_path: str | Path, public_path: str | Path | None = None) -> tuple[Path, Path, str]:
    """A new Ed25519 key pair: the private key (mode 0600, never overwritten) and the public
    key as PEM files; returns their paths and the public key's fingerprint.

    Raises:
        FileExistsError: either file exists already.
    """
    priv, pub = Path(private_path), Path(public_path) if public_path else public_key_path(private_path)
    for p in (priv, pub):
        if p.exists():
            raise FileExistsError(errno.EEXIST, "exists; refusing to overwrite a key", str(p))
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption())
    priv.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(priv, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    pub.parent.mkdir(parents=True, exist_ok=True)
    pub.write_bytes(key.public_key().public_bytes(Encoding.PEM, PublicFormat.SubjectPublicKeyInfo))
    return priv, pub, key_fingerprint(key.public_key())
