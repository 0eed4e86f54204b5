"""ONNX export round trip and every validation failure, each with its own message."""

import dataclasses
import json

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from econav.cli import main
from econav.controller.policy import (
    FIELDS,
    OnnxPolicy,
    content_hash,
    graph_digest,
    manifest,
    parse_metadata,
    read_model,
)
from econav.errors import PolicyError
from econav.export.onnx_export import attach_metadata, export_checkpoint, set_metadata_props, to_onnx_bytes
from econav.export.validate import validate
from econav.training.agent import DQNConfig
from econav.training.dqn import train

FAST = {"total_steps": 300, "learning_starts": 100, "buffer_size": 1000, "target_update": 100}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A freshly trained tiny AD-Dueling model (attention and dueling in the graph) and its export."""
    d = tmp_path_factory.mktemp("run")
    train(
        DQNConfig(algo="ad-dueling", world="desert", hidden=32, d_attn=16, heads=2, **FAST), d, progress=False
    )
    result = export_checkpoint(d / "checkpoint.pt", d / "policy.onnx")
    return d / "checkpoint.pt", result


def props(path):
    return {p.key: p.value for p in onnx.load(path).metadata_props}


def rewrite(src, dst, edit, restamp=False):
    """Copy a policy file with ``edit(model)`` applied, keeping its stored hash, or with
    ``restamp`` hashing the edited fields again (as an exporter with other constants would)."""
    model = onnx.load(src)
    edit(model)
    if restamp:
        fields = {p.key: p.value for p in model.metadata_props if p.key[len("econav.") :] in FIELDS}
        dst.write_bytes(set_metadata_props(model, fields))
    else:
        onnx.save(model, dst)
    return dst


def test_round_trip_passes_every_check(trained):
    ckpt, result = trained
    report = validate(result.path, ckpt, states=10_000, episodes=1)
    assert report.ok, [c for c in report.checks if not c.ok]
    names = [c.name for c in report.checks]
    assert names == [
        "file", "checker", "opset", "ops", "metadata", "signature", "checkpoint", "q_values", "closed_loop",
    ]  # fmt: skip
    assert report.latency_us["median"] > 0
    m = OnnxPolicy(result.path).metadata
    assert m.world.kind == "desert" and m.world.goal == (7.0, 1.0) and not m.goal_conditioned
    assert m.training["config"]["algo"] == "ad-dueling" and m.training["steps"] == 300


def test_onnx_matches_torch_on_a_batch(trained):
    from econav.training.checkpoint import policy_from_checkpoint

    ckpt, result = trained
    _, net = policy_from_checkpoint(ckpt)
    x = np.random.default_rng(1).uniform(0, 1, (500, 8)).astype(np.float32)
    policy = OnnxPolicy(result.path)
    q = policy.session.run(None, {"state": x})[0]
    np.testing.assert_allclose(q, net(torch.from_numpy(x)).detach().numpy(), atol=1e-5)


def test_truncated_and_corrupt_files_are_file_errors(trained, tmp_path):
    _, result = trained
    data = result.path.read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(data[: len(data) // 2])
    noise = tmp_path / "noise.onnx"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    for bad in (cut, noise, tmp_path / "missing.onnx"):
        report = validate(bad)
        assert not report.ok and report.checks[-1].name == "file", report.checks
        with pytest.raises(PolicyError) as e:
            OnnxPolicy(bad)
        assert e.value.check == "file" and str(bad) in str(e.value)


def test_missing_metadata_is_named(trained, tmp_path):
    _, result = trained

    def drop_world(model):
        kept = [p for p in model.metadata_props if p.key != "econav.world"]
        del model.metadata_props[:]
        model.metadata_props.extend(kept)

    bad = rewrite(result.path, tmp_path / "noworld.onnx", drop_world)
    report = validate(bad)
    assert not report.ok and "econav.world is missing" in report.checks[-1].detail


def test_foreign_onnx_without_metadata_is_refused(tmp_path):
    bad = tmp_path / "foreign.onnx"
    bad.write_bytes(to_onnx_bytes(torch.nn.Sequential(torch.nn.Linear(8, 6))))
    with pytest.raises(PolicyError, match=r"econav\.schema is missing"):
        OnnxPolicy(bad)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("action_table", [[6.0] * 4] * 6, "econav.action_table differs"),
        ("decision_period_s", 0.2, "econav.decision_period_s is 0.2 s"),
        ("obs_names", ["goal_dist"] * 8, "econav.obs_names"),
        ("schema", 99, "econav.schema is 99"),
    ],
)
def test_metadata_mismatch_names_the_field(trained, tmp_path, field, value, message):
    _, result = trained

    def edit(model):
        for p in model.metadata_props:
            if p.key == "econav." + field:
                p.value = json.dumps(value)

    edited = validate(rewrite(result.path, tmp_path / "e.onnx", edit))
    assert not edited.ok and edited.checks[-1].name == "metadata"
    if field == "schema":
        assert message in edited.checks[-1].detail
    else:
        assert f"econav.{field} changed after export (hash mismatch)" in edited.checks[-1].detail
    report = validate(rewrite(result.path, tmp_path / "m.onnx", edit, restamp=True))
    assert not report.ok and report.checks[-1].name == "metadata" and message in report.checks[-1].detail


def _scale_first_weight(model):
    init = model.graph.initializer[0]
    w = numpy_helper.to_array(init).copy()
    init.CopyFrom(numpy_helper.from_array(w * 1.01, init.name))


def test_altered_weights_break_the_content_hash(trained, tmp_path):
    _, result = trained
    report = validate(rewrite(result.path, tmp_path / "w.onnx", _scale_first_weight))
    assert not report.ok and "the graph (weights or nodes) changed after export" in report.checks[-1].detail


def test_altered_weights_with_a_recomputed_hash_fail_against_the_checkpoint(trained, tmp_path):
    ckpt, result = trained
    model = onnx.load(result.path)
    _scale_first_weight(model)
    meta = parse_metadata({p.key: p.value for p in model.metadata_props})
    bad = tmp_path / "rehashed.onnx"
    bad.write_bytes(attach_metadata(model.SerializeToString(), meta))
    assert validate(bad).ok  # self-consistent: only the checkpoint can tell
    report = validate(bad, ckpt, states=2_000, episodes=0)
    failed = [c for c in report.checks if not c.ok]
    assert [c.name for c in failed] == ["q_values"] and "max |dQ|" in failed[0].detail


@pytest.mark.parametrize(
    ("net", "message"),
    [
        (torch.nn.Linear(7, 6), "model input 'state' has shape [None, 7]; expected [batch, 8]"),
        (torch.nn.Linear(8, 5), "model output 'q_values' has shape"),
    ],
)
def test_wrong_input_size_or_action_count_is_a_signature_error(trained, tmp_path, net, message):
    _, result = trained
    meta = OnnxPolicy(result.path).metadata
    net.eval()
    buf = tmp_path / "n.onnx"
    with torch.no_grad():
        torch.onnx.export(
            net, (torch.zeros(1, net.in_features),), buf, input_names=["state"], output_names=["q_values"],
            dynamic_axes={"state": {0: "batch"}, "q_values": {0: "batch"}}, opset_version=17, dynamo=False,
        )  # fmt: skip
    buf.write_bytes(attach_metadata(buf.read_bytes(), meta))
    report = validate(buf)
    assert not report.ok and report.checks[-1].name == "signature"
    assert (
        message.replace("None", "'batch'") in report.checks[-1].detail or message in report.checks[-1].detail
    )


def test_checkpoint_of_another_run_is_refused(trained, tmp_path):
    _, result = trained
    train(DQNConfig(algo="dqn", world="desert", **FAST), tmp_path, progress=False)
    report = validate(result.path, tmp_path / "checkpoint.pt", states=100, episodes=0)
    assert (
        not report.ok
        and report.checks[-1].name == "checkpoint"
        and "differs in: algo" in report.checks[-1].detail
    )


def test_content_hash_is_of_the_graph_the_header_and_every_field(trained):
    _, result = trained
    parts, props = read_model(result.path.read_bytes())
    digests = manifest(parts, props)
    assert set(digests) == {"graph", "header", *(f"econav.{n}" for n in FIELDS)}
    assert json.loads(props["econav.digests"]) == digests
    assert content_hash(digests) == OnnxPolicy(result.path).metadata.content_hash
    model = onnx.load(result.path)
    model.doc_string = "edited description"  # outside the graph, inside the header
    edited, _ = read_model(model.SerializeToString())
    assert graph_digest(model.SerializeToString()) == edited.graph == parts.graph
    assert edited.header != parts.header
    assert dataclasses.is_dataclass(result.metadata)


def test_cli_export_and_validate(trained, tmp_path, capsys):
    ckpt, _ = trained
    out = tmp_path / "cli.onnx"
    assert main(["export", str(ckpt), "--out", str(out)]) == 0
    assert "sha256:" in capsys.readouterr().out
    assert main(["validate", str(out), "--checkpoint", str(ckpt), "--states", "500", "--episodes", "0"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("valid")
    out.write_bytes(b"not onnx")
    assert main(["validate", str(out)]) == 1
    assert "FAIL file" in capsys.readouterr().out
    assert main(["export", str(tmp_path / "nope.pt"), "--out", str(out)]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    assert main(["export", str(ckpt), "--out", str(tmp_path / "x.bin")]) == 2
    assert "ends in .onnx" in capsys.readouterr().err


def test_cli_export_signs_and_validate_checks_the_signer(trained, tmp_path, capsys):
    ckpt, _ = trained
    key, pub = tmp_path / "k.pem", tmp_path / "k.pub.pem"
    assert main(["keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    out = tmp_path / "signed.onnx"
    assert main(["export", str(ckpt), "--out", str(out), "--sign-key", str(key)]) == 0
    assert "signed by sha256:" in capsys.readouterr().out
    assert main(["validate", str(out), "--trusted-key", str(pub), "--states", "100", "--episodes", "0"]) == 0
    assert "Ed25519-signed by the trusted key" in capsys.readouterr().out
    other = tmp_path / "o.pem"
    assert main(["keygen", "--out", str(other)]) == 0
    capsys.readouterr()
    assert main(["validate", str(out), "--trusted-key", str(tmp_path / "o.pub.pem")]) == 1
    assert "FAIL signature" in capsys.readouterr().out
    assert main(["export", str(ckpt), "--out", str(out), "--sign-key", str(pub)]) == 2
    assert "not a PEM private key" in capsys.readouterr().err


def test_a_best_network_of_a_run_with_training_aids_exports_and_validates(tmp_path):
    # best.pt (in-training evaluation) keeps its step at the top level; the run's route starts
    # along the shaping field need the reward, which export and validation do not build
    cfg = DQNConfig(algo="dqn", world="forest", hidden=32, eval_every=200, eval_episodes=1,
                    env={"route_start_prob": 0.5, "route_start_route": "shaping", "t_max": 30},
                    reward={"progress_weight": 40.0, "progress_potential": "oracle"}, **FAST)  # fmt: skip
    train(cfg, tmp_path, progress=False)
    best = torch.load(tmp_path / "best.pt", weights_only=False)
    result = export_checkpoint(tmp_path / "best.pt", tmp_path / "policy.onnx")
    assert OnnxPolicy(result.path).metadata.training["steps"] == best["step"] > 0
    report = validate(result.path, tmp_path / "best.pt", states=1000, episodes=1)
    assert report.ok, [c for c in report.checks if not c.ok]
