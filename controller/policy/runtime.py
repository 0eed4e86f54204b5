"""The onboard policy runtime: a policy file's bytes checked (schema, content hash, signature,
fields) and run by onnxruntime on the CPU, one state at a time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import N_ACTIONS
from econav.controller.policy.schema import (
    INPUT_NAME,
    OUTPUT_NAME,
    PolicyMetadata,
    check_metadata,
    check_schema,
    parse_metadata,
)
from econav.controller.policy.signing import check_signed, load_public_key
from econav.controller.policy.stamp import (
    check_integrity,
    read_model,
)
from econav.controller.state import OBS_SIZE
from econav.errors import PolicyError

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey


def read_metadata(
    model_bytes: bytes, trusted_key: str | Path | bytes | Ed25519PublicKey | None = None
) -> PolicyMetadata:
    """The checked metadata of a policy file's bytes, without onnxruntime: the file walks
    (:func:`read_model`), its schema is this econav's, the content hash covers the graph and
    every field (:func:`check_integrity`), with ``trusted_key`` it is signed by that key
    (:func:`check_signed`), and the fields decode and fit this econav (:func:`check_metadata`).

    Raises:
        PolicyError: naming the check ("file", "metadata", "signature") and the field.
    """
    model, props = read_model(model_bytes)
    check_schema(props)
    digest = check_integrity(model, props)
    if trusted_key is not None:
        check_signed(props, digest, load_public_key(trusted_key))
    meta = parse_metadata(props)
    check_metadata(meta)
    return meta


def verify_signature(
    policy_path: str | Path, trusted_public_key: str | Path | bytes | Ed25519PublicKey
) -> str:
    """The signer's fingerprint when the policy file is intact and signed by the trusted key.

    Raises:
        PolicyError: the file is unreadable, fails its content hash (the field named), or is
            unsigned, signed by another key, or wrongly signed ("signature").
    """
    key = load_public_key(trusted_public_key)
    try:
        data = Path(policy_path).read_bytes()
    except OSError as e:
        raise PolicyError(f"{policy_path}: cannot read policy file ({e.strerror or e})", "file") from None
    try:
        model, props = read_model(data)
        check_schema(props)
        return check_signed(props, check_integrity(model, props), key)
    except PolicyError as e:
        raise PolicyError(f"{policy_path}: {e}", e.check) from None


# ---- the onboard runtime ---------------------------------------------------------------------
class OnnxPolicy:
    """A validated policy file run by onnxruntime on the CPU, one state at a time.

    Loading checks, in order: the file can be read and walked; its metadata passes
    :func:`read_metadata` (schema, content hash over the graph and every field, with
    ``trusted_key`` the Ed25519 signature of that key, and the fields against this econav);
    onnxruntime opens it; the model has one float32 input ``state`` [N, 8] and one float32
    output ``q_values`` [N, 6]; and a probe state gives finite Q-values. Any failure raises
    PolicyError naming it.

    Args:
        path: the policy file.
        threads: onnxruntime's intra-op threads.
        trusted_key: an Ed25519 public key (PEM file path, PEM bytes or the key) the file must
            be signed by; None accepts a file signed or not.
    """

    def __init__(
        self,
        path: str | Path,
        threads: int = 1,
        trusted_key: str | Path | bytes | Ed25519PublicKey | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        try:
            data = self.path.read_bytes()
        except OSError as e:
            raise PolicyError(f"{path}: cannot read policy file ({e.strerror or e})", "file") from None
        if not data:
            raise PolicyError(f"{path}: empty policy file", "file")
        try:
            self.metadata = read_metadata(data, trusted_key)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        self.verified_signer = self.metadata.signer if trusted_key is not None else None
        """The signer's fingerprint when a trusted key verified the file, else None."""
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for bad models
            raise PolicyError(
                f"{path}: onnxruntime cannot load it ({type(e).__name__}: {e})", "ops"
            ) from None
        self.obs_size = len(self.metadata.obs_names)
        """Length of the state the policy reads (8, or the goal-conditioned state's 17)."""
        try:
            check_signature(self.session, self.obs_size)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        q = self.q_values(np.full(self.obs_size, 0.5, np.float32))
        if not np.all(np.isfinite(q)):
            raise PolicyError(f"{path}: the network returns non-finite Q-values", "signature")

    def q_values(self, state: NDArray[np.float32]) -> NDArray[np.float32]:
        """Q-values (6,) of one state vector (obs_size,)."""
        x = np.ascontiguousarray(state, dtype=np.float32).reshape(1, self.obs_size)
        q: NDArray[np.float32] = self.session.run([OUTPUT_NAME], {INPUT_NAME: x})[0][0]
        return q

    def act(self, state: NDArray[np.float32]) -> tuple[int, NDArray[np.float32]]:
        """The greedy action and the Q-values of one state."""
        q = self.q_values(state)
        return int(np.argmax(q)), q


def check_signature(session: Any, obs_size: int = OBS_SIZE) -> None:
    """One float32 input ``state`` [N, obs_size] and one float32 output ``q_values`` [N, 6]."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
        raise PolicyError(
            f"model inputs are {[i.name for i in inputs]}; expected one named {INPUT_NAME!r}", "signature"
        )
    if len(outputs) != 1 or outputs[0].name != OUTPUT_NAME:
        raise PolicyError(
            f"model outputs are {[o.name for o in outputs]}; expected one named {OUTPUT_NAME!r}", "signature"
        )
    for what, arg, size in (("input", inputs[0], obs_size), ("output", outputs[0], N_ACTIONS)):
        if arg.type != "tensor(float)":
            raise PolicyError(
                f"model {what} {arg.name!r} has type {arg.type}; expected tensor(float)", "signature"
            )
        shape = list(arg.shape)
        if len(shape) != 2 or shape[1] != size:
            raise PolicyError(
                f"model {what} {arg.name!r} has shape {shape}; expected [batch, {size}]", "signature"
            )
