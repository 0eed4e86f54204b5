"""The content hash covers the graph and every metadata field the controller reads: a shipped
policy's copy with a field changed, added or removed is refused by ``econav validate`` and by
``OnnxPolicy`` with the field named; schema-1 files are refused and re-stamped with the graph's
bytes unchanged; Ed25519 signatures bind the content hash to a trusted key."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import numpy_helper

from econav.cli import main
from econav.controller.policy import (
    FIELDS,
    OnnxPolicy,
    load_public_key,
    read_metadata,
    read_model,
    verify_signature,
)
from econav.errors import PolicyError
from econav.export.onnx_export import set_metadata_props
from econav.export.restamp import restamp, restamp_bytes
from econav.export.signing import load_private_key, write_key_pair

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ("desert", "forest", "rocky")
DESERT = ROOT / "policies" / "desert.onnx"

SPEC = {"dist_scale": 56.0, "range_max": 2.0, "range_min": 0.01, "size_x": 40.0, "size_y": 40.0,
        "x_min": -20.0, "y_min": -20.0}  # fmt: skip
WORLD = {"goal": [-7.0, 5.0], "goal_radius": 0.5, "kind": "desert", "seed": 0, "start": [-7.5, -3.0],
         "start_yaw": 0.27}  # fmt: skip
EDITS = {
    "schema": (3, "metadata field econav.schema is 3"),
    "obs_names": (["goal_dist"] * 8, None),
    "obs_spec": (SPEC, None),
    "action_table": ([[6.0] * 4] * 6, None),
    "action_units": ("deg/s", None),
    "wheel_order": (["FR", "FL", "RR", "RL"], None),
    "decision_period_s": (0.2, None),
    "control_hz": (25.0, None),
    "world": (WORLD, None),
    "goal_conditioned": (True, None),
    "training": ({"config": {}, "steps": 1}, None),
    "version": ("9.9.9", None),
}
"""A changed value for every field of the schema, and the message when it is not the hash's."""


def props_of(path):
    return read_model(Path(path).read_bytes())[1]


def edited(src, dst, edit):
    """Copy a policy file with ``edit(model)`` applied to its ModelProto, stamps untouched."""
    model = onnx.load(src)
    edit(model)
    onnx.save(model, dst)
    return dst


def set_field(key, value):
    def edit(model):
        (p,) = [p for p in model.metadata_props if p.key == key]
        p.value = value

    return edit


def refused(path, message, capsys, check="metadata", **kwargs):
    """``OnnxPolicy`` raises PolicyError with ``message`` and ``econav validate`` fails with it."""
    with pytest.raises(PolicyError) as e:
        OnnxPolicy(path, **kwargs)
    assert message in str(e.value) and e.value.check == check, str(e.value)
    argv = ["validate", str(path)]
    if "trusted_key" in kwargs:
        argv += ["--trusted-key", str(kwargs["trusted_key"])]
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert f"FAIL {check}" in out and message in out and out.rstrip().endswith("INVALID"), out


def schema1(path, dst):
    """The schema-1 form of a re-stamped file: the same fields, the graph's digest as the
    content hash, no manifest (what econav export wrote before schema 2)."""
    parts, props = read_model(Path(path).read_bytes())
    old = {f"econav.{n}": props[f"econav.{n}"] for n in FIELDS}
    old["econav.schema"] = "1"
    old["econav.content_hash"] = json.dumps(parts.graph)
    model = onnx.load(path)
    del model.metadata_props[:]
    for k, v in old.items():
        model.metadata_props.add(key=k, value=v)
    onnx.save(model, dst)
    return dst


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    a, b = write_key_pair(d / "a.pem"), write_key_pair(d / "b.pem")
    return {"a": a, "b": b}


# ---- the content hash ---------------------------------------------------------------------
def test_every_schema_field_has_an_edit():
    assert set(EDITS) == set(FIELDS)


@pytest.mark.parametrize("world", WORLDS)
def test_shipped_policies_load_and_their_cards_give_the_hash(world, capsys):
    path = ROOT / "policies" / f"{world}.onnx"
    meta = OnnxPolicy(path).metadata
    assert meta.schema == 2 and meta.world.kind == world and meta.signer is None
    assert meta.content_hash in (ROOT / "policies" / f"{world}.md").read_text()
    assert main(["validate", str(path)]) == 0
    assert capsys.readouterr().out.rstrip().endswith("valid")


@pytest.mark.parametrize("field", FIELDS)
def test_a_changed_field_is_refused_by_name(field, tmp_path, capsys):
    value, message = EDITS[field]
    key = f"econav.{field}"
    assert json.dumps(value, sort_keys=True) != props_of(DESERT)[key]
    bad = edited(DESERT, tmp_path / "bad.onnx", set_field(key, json.dumps(value, sort_keys=True)))
    refused(bad, message or f"metadata field {key} changed after export (hash mismatch)", capsys)


@pytest.mark.parametrize("field", ["world", "obs_spec"])
def test_run_refuses_to_drive_with_a_changed_goal_or_scaling(field, tmp_path, capsys):
    key = f"econav.{field}"
    bad = edited(DESERT, tmp_path / "bad.onnx", set_field(key, json.dumps(EDITS[field][0], sort_keys=True)))
    assert main(["run", "--policy", str(bad), "--no-telemetry", "--max-cycles", "1"]) == 2
    err = capsys.readouterr().err
    assert "refusing to drive" in err and f"metadata field {key} changed after export (hash mismatch)" in err


def test_the_exact_stored_text_is_hashed(tmp_path, capsys):
    # the same JSON value written differently is a changed field too
    bad = edited(DESERT, tmp_path / "ws.onnx", set_field("econav.control_hz", "50.0 "))
    refused(bad, "metadata field econav.control_hz changed after export (hash mismatch)", capsys)


def test_added_removed_and_duplicated_fields_are_named(tmp_path, capsys):
    added = edited(
        DESERT, tmp_path / "add.onnx", lambda m: m.metadata_props.add(key="econav.goal", value="[0, 0]")
    )
    refused(
        added, "metadata field econav.goal was added after export (not covered by the content hash)", capsys
    )

    def drop_obs_spec(model):
        kept = [p for p in model.metadata_props if p.key != "econav.obs_spec"]
        del model.metadata_props[:]
        model.metadata_props.extend(kept)

    removed = edited(DESERT, tmp_path / "rm.onnx", drop_obs_spec)
    refused(
        removed, "metadata field econav.obs_spec is missing (removed after export: hash mismatch)", capsys
    )
    twice = edited(
        DESERT, tmp_path / "dup.onnx", lambda m: m.metadata_props.add(key="econav.world", value="{}")
    )
    with pytest.raises(PolicyError, match=r"metadata field econav\.world appears twice"):
        OnnxPolicy(twice)
    assert main(["validate", str(twice)]) == 1  # onnx.checker refuses duplicate keys first
    assert "FAIL checker" in capsys.readouterr().out


def test_a_key_outside_the_econav_prefix_is_ignored(tmp_path):
    other = edited(DESERT, tmp_path / "o.onnx", lambda m: m.metadata_props.add(key="author", value="someone"))
    assert OnnxPolicy(other).metadata.content_hash == OnnxPolicy(DESERT).metadata.content_hash


def test_a_field_changed_with_its_digest_breaks_the_content_hash(tmp_path, capsys):
    parts, props = read_model(DESERT.read_bytes())
    world = json.dumps(WORLD, sort_keys=True)
    digests = json.loads(props["econav.digests"])
    from econav.controller.policy import canonical_manifest, manifest

    digests["econav.world"] = manifest(parts, {"econav.world": world})["econav.world"]

    def edit(model):
        set_field("econav.world", world)(model)
        set_field("econav.digests", canonical_manifest(digests))(model)

    bad = edited(DESERT, tmp_path / "both.onnx", edit)
    refused(bad, "the manifest does not hash to the content hash", capsys)
    hashed = edited(
        DESERT, tmp_path / "h.onnx", set_field("econav.content_hash", json.dumps("sha256:" + "0" * 64))
    )
    refused(hashed, "the manifest does not hash to the content hash", capsys)


def test_changed_weights_are_named(tmp_path, capsys):
    def scale(model):
        init = model.graph.initializer[0]
        init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init) * 1.01, init.name))

    refused(
        edited(DESERT, tmp_path / "w.onnx", scale),
        "the graph (weights or nodes) changed after export",
        capsys,
    )


def test_a_changed_header_is_named(tmp_path, capsys):
    def opset_13(model):
        model.opset_import[0].version = 13  # Softmax, for one, reads its axis differently there

    message = "the model header (ir_version, opset_import, producer or doc_string) changed after export"
    opset = edited(DESERT, tmp_path / "o.onnx", opset_13)
    with pytest.raises(PolicyError, match=re.escape(message)):
        OnnxPolicy(opset)  # the controller: no onnx.checker on board
    assert main(["validate", str(opset)]) == 1 and "FAIL checker" in capsys.readouterr().out
    doc = edited(DESERT, tmp_path / "d.onnx", lambda m: setattr(m, "doc_string", "another network"))
    refused(doc, message, capsys)


# ---- schema 1 and re-stamping ------------------------------------------------------------
def test_a_schema1_file_is_refused_with_what_to_do(tmp_path, capsys):
    old = schema1(DESERT, tmp_path / "old.onnx")
    refused(old, "econav.schema is 1: a schema-1 file's content hash covers the graph only", capsys)
    with pytest.raises(PolicyError, match=r"econav export --restamp OLD\.onnx --out NEW\.onnx"):
        OnnxPolicy(old)


@pytest.mark.parametrize("world", WORLDS)
def test_restamping_the_schema1_form_gives_the_shipped_file(world, tmp_path):
    shipped = ROOT / "policies" / f"{world}.onnx"
    old = schema1(shipped, tmp_path / "old.onnx")
    assert restamp_bytes(old.read_bytes()) == shipped.read_bytes()


def test_a_restamped_file_gives_the_old_q_values_bit_for_bit(tmp_path, capsys):
    old = schema1(DESERT, tmp_path / "old.onnx")
    new = tmp_path / "new.onnx"
    assert main(["export", "--restamp", str(old), "--out", str(new)]) == 0
    assert OnnxPolicy(new).metadata.content_hash in capsys.readouterr().out
    assert read_model(old.read_bytes())[0] == read_model(new.read_bytes())[0]
    x = np.random.default_rng(3).uniform(0, 1, (5000, 8)).astype(np.float32)
    q_old, q_new = (ort.InferenceSession(p.read_bytes()).run(None, {"state": x})[0] for p in (old, new))
    assert q_old.tobytes() == q_new.tobytes()
    assert read_metadata(new.read_bytes()) == OnnxPolicy(DESERT).metadata


def test_restamping_refuses_a_schema1_file_whose_graph_changed(tmp_path, capsys):
    def scale(model):
        init = model.graph.initializer[0]
        init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init) * 1.01, init.name))

    bad = edited(schema1(DESERT, tmp_path / "old.onnx"), tmp_path / "bad.onnx", scale)
    assert main(["export", "--restamp", str(bad), "--out", str(tmp_path / "new.onnx")]) == 2
    assert "does not match the graph" in capsys.readouterr().err and not (tmp_path / "new.onnx").exists()
    assert main(["export", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "not both or neither" in capsys.readouterr().err


# ---- signatures -------------------------------------------------------------------------
def signed(tmp_path, key, name="signed.onnx"):
    return restamp(DESERT, tmp_path / name, key).path


def test_a_good_signature_is_accepted(tmp_path, keys, capsys):
    priv, pub, fingerprint = keys["a"]
    path = signed(tmp_path, priv)
    policy = OnnxPolicy(path, trusted_key=pub)
    assert policy.verified_signer == fingerprint == policy.metadata.signer
    assert policy.metadata.content_hash == OnnxPolicy(DESERT).metadata.content_hash  # outside the hash
    assert verify_signature(path, pub) == fingerprint
    assert verify_signature(path, pub.read_bytes()) == fingerprint
    assert main(["validate", str(path), "--trusted-key", str(pub)]) == 0
    out = capsys.readouterr().out
    assert "Ed25519-signed by the trusted key" in out and out.rstrip().endswith("valid")
    assert OnnxPolicy(path).verified_signer is None  # no trusted key: loads, signature unchecked
    assert main(["validate", str(path)]) == 0 and "not checked (no trusted key)" in capsys.readouterr().out


def test_unsigned_is_refused_when_a_key_is_trusted(keys, capsys):
    _, pub, _ = keys["a"]
    refused(DESERT, "the policy is not signed", capsys, check="signature", trusted_key=pub)
    with pytest.raises(PolicyError, match="not signed") as e:
        verify_signature(DESERT, pub)
    assert e.value.check == "signature"


def test_another_signer_is_refused(tmp_path, keys, capsys):
    path = signed(tmp_path, keys["a"][0])
    _, pub_b, fp_b = keys["b"]
    refused(path, f"not by the trusted key {fp_b}", capsys, check="signature", trusted_key=pub_b)

    # a's signature under b's fingerprint does not verify with b's key
    forged = edited(path, tmp_path / "forged.onnx", set_field("econav.signer", json.dumps(fp_b)))
    refused(
        forged,
        "econav.signature does not verify with the trusted key",
        capsys,
        "signature",
        trusted_key=pub_b,
    )


def test_tampered_metadata_with_a_valid_old_signature_is_refused(tmp_path, keys, capsys):
    priv, pub, _ = keys["a"]
    path = signed(tmp_path, priv)
    goal = json.dumps(WORLD, sort_keys=True)
    naive = edited(path, tmp_path / "naive.onnx", set_field("econav.world", goal))
    refused(naive, "metadata field econav.world changed after export", capsys, trusted_key=pub)

    # the field changed and every hash recomputed, the old signature kept: only the key can tell
    model = onnx.load(naive)
    props = {p.key: p.value for p in model.metadata_props}
    fields = {f"econav.{n}": props[f"econav.{n}"] for n in FIELDS}
    sig = {k: props[k] for k in ("econav.signature", "econav.signer")}
    rehashed = tmp_path / "rehashed.onnx"
    rehashed.write_bytes(set_metadata_props(model, fields, signature=sig))
    assert OnnxPolicy(rehashed).metadata.world.goal == (-7.0, 5.0)  # no trusted key: accepted
    refused(rehashed, "econav.signature does not verify", capsys, check="signature", trusted_key=pub)


def test_bad_key_files_are_refused(tmp_path, keys):
    bad = tmp_path / "bad.pem"
    bad.write_text("not a key")
    for key in (bad, tmp_path / "missing.pem", keys["a"][0]):  # the last one: a private key
        with pytest.raises(PolicyError) as e:
            OnnxPolicy(DESERT, trusted_key=key)
        assert e.value.check == "signature" and "trusted key" in str(e.value)
    with pytest.raises(PolicyError, match="not a PEM private key"):
        load_private_key(bad)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")
def test_an_openssl_key_pair_signs_and_verifies(tmp_path):
    priv, pub = tmp_path / "k.pem", tmp_path / "k.pub.pem"
    subprocess.run(["openssl", "genpkey", "-algorithm", "ed25519", "-out", str(priv)], check=True)
    subprocess.run(["openssl", "pkey", "-in", str(priv), "-pubout", "-out", str(pub)], check=True)
    load_public_key(pub)
    path = signed(tmp_path, priv)
    assert verify_signature(path, pub) == OnnxPolicy(path, trusted_key=pub).metadata.signer


def test_keygen_writes_a_pair_and_never_overwrites(tmp_path, capsys):
    key = tmp_path / "k.pem"
    assert main(["keygen", "--out", str(key)]) == 0
    out = capsys.readouterr().out
    pub = tmp_path / "k.pub.pem"
    assert (os.stat(key).st_mode & 0o777) == 0o600 and pub.read_text().startswith("-----BEGIN PUBLIC KEY")
    path = tmp_path / "s.onnx"
    assert main(["export", "--restamp", str(DESERT), "--out", str(path), "--sign-key", str(key)]) == 0
    assert verify_signature(path, pub) in out and "signed by" in capsys.readouterr().out
    assert main(["keygen", "--out", str(key)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
