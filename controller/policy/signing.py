"""Ed25519 signatures of policy files: the signed message, key fingerprints, loading a
trusted public key and checking a file's signature against it (``cryptography`` is imported
only when a key is used)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from econav.controller.policy.schema import (
    PREFIX,
    SIGNATURE,
    SIGNED_PREFIX,
    signature_fields,
)
from econav.controller.policy.stamp import (
    sha256_digest,
)
from econav.errors import PolicyError

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey


# ---- signatures ---------------------------------------------------------------------------
def signed_message(content_hash: str) -> bytes:
    """The bytes an Ed25519 policy signature signs: :data:`SIGNED_PREFIX` + the content hash."""
    return SIGNED_PREFIX + content_hash.encode("ascii")


def key_fingerprint(public_key: Ed25519PublicKey) -> str:
    """ "sha256:<hex>" of the 32 raw bytes of an Ed25519 public key."""
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    return sha256_digest(public_key.public_bytes(Encoding.Raw, PublicFormat.Raw))


def load_public_key(key: str | Path | bytes | Ed25519PublicKey) -> Ed25519PublicKey:
    """An Ed25519 public key from a PEM file's path, PEM bytes, or the key itself.

    The PEM is a SubjectPublicKeyInfo ("-----BEGIN PUBLIC KEY-----"), as written by
    ``econav keygen`` or ``openssl pkey -in KEY.pem -pubout``.

    Raises:
        PolicyError: unreadable, not PEM, or not an Ed25519 public key ("signature").
    """
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    from cryptography.hazmat.primitives.serialization import load_pem_public_key

    if isinstance(key, Ed25519PublicKey):
        return key
    where = "the trusted key" if isinstance(key, bytes) else f"trusted key {key}"
    if isinstance(key, bytes):
        pem = key
    else:
        try:
            pem = Path(key).read_bytes()
        except OSError as e:
            raise PolicyError(f"{where}: cannot read it ({e.strerror or e})", "signature") from None
    try:
        loaded = load_pem_public_key(pem)
    except (ValueError, TypeError) as e:
        raise PolicyError(f"{where}: not a PEM public key ({e})", "signature") from None
    if not isinstance(loaded, Ed25519PublicKey):
        raise PolicyError(f"{where}: a {type(loaded).__name__}, not an Ed25519 public key", "signature")
    return loaded


def check_signed(props: dict[str, str], content_hash: str, trusted_key: Ed25519PublicKey) -> str:
    """The signer's fingerprint when the file is signed by ``trusted_key`` over ``content_hash``
    (checked beforehand by :func:`check_integrity`).

    Raises:
        PolicyError: unsigned, signed by another key, or a signature that does not verify
            ("signature").
    """
    from cryptography.exceptions import InvalidSignature

    trusted = key_fingerprint(trusted_key)
    try:
        fields_ = signature_fields(props)
    except PolicyError as e:
        raise PolicyError(str(e), "signature") from None
    if fields_ is None:
        raise PolicyError(
            f"the policy is not signed (no {PREFIX}{SIGNATURE}); a trusted key ({trusted}) needs a file "
            "signed with econav export --sign-key",
            "signature",
        )
    sig, signer = fields_
    if signer != trusted:
        raise PolicyError(
            f"the policy is signed by key {signer}, not by the trusted key {trusted}", "signature"
        )
    try:
        trusted_key.verify(sig, signed_message(content_hash))
    except InvalidSignature:
        raise PolicyError(
            f"metadata field {PREFIX}{SIGNATURE} does not verify with the trusted key {trusted}: the "
            f"content hash {content_hash} is not the one signed (graph or metadata changed after signing)",
            "signature",
        ) from None
    return signer
