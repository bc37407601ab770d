"""Encoded uploads and the adaptive trigger over sb3_lapg.torchrun: the PAYLOAD carries the codec's bytes, the
transport's bytes equal the ledger's (the formula of docs/distributed.md, exactly), a real multi-process gloo run
equals the simulation bit for bit, and a resumed run (the learners' residuals sent back with RESTORE) ends where
the uninterrupted one ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_lapg.common.codecs import UploadCodec
from sb3_lapg.torchrun import simulate
from sb3_lapg.torchrun.auth import MessageAuth
from sb3_lapg.torchrun.protocol import REPORT_NBYTES, TAG_PAYLOAD, MessageError, Wire, header_nbytes
from sb3_lapg.torchrun.runlog import read_rows
from tests.test_distributed import ITERATIONS, N_STEPS, M, config_for, load, masks, run_args, torchrun

# the adaptive trigger with int8 uploads: the budget makes it both upload and skip within 6 iterations
INT8_HP = [f"n_steps={N_STEPS}", "learning_rate=0.002", "trigger=adaptive", "upload_budget=0.5", "upload_codec=int8"]
INT4_HP = [f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=0.1", "upload_codec=int4", "error_feedback=false",
           "codec_rounding=deterministic"]


def _bytes_formula(rows: list[dict[str, str]], nbytes: int) -> list[int]:
    """docs/distributed.md: up = 48·M + B·|M^k|, B the codec's upload size."""
    return [M * REPORT_NBYTES + int(r["uploads"]) * nbytes for r in rows]


@pytest.fixture(scope="module")
def int8_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("int8")
    done = torchrun(run_args("lapg", root / "dist", hp=INT8_HP), root)
    assert done.returncode == 0, done.stderr[-3000:]
    simulate(config_for("lapg", root / "sim", hp=INT8_HP))
    return {"dist": root / "dist", "sim": root / "sim"}


def test_gloo_run_with_int8_uploads_equals_the_simulation(int8_runs: dict[str, Path]) -> None:
    dist_rows, sim_rows = read_rows(int8_runs["dist"] / "traffic.csv"), read_rows(int8_runs["sim"] / "traffic.csv")
    assert masks(dist_rows) == masks(sim_rows)
    pattern = masks(dist_rows)
    assert pattern[0] == "1" * M and any(p != "1" * M for p in pattern[1:]) and any(p != "0" * M for p in pattern[1:])
    dist, sim = load(int8_runs["dist"], INT8_HP), load(int8_runs["sim"], INT8_HP)
    assert th.equal(dist.parameter_vector(), sim.parameter_vector())
    assert th.equal(dist.lagged_gradients, sim.lagged_gradients)
    for key, value in sim.rule.state_dict().items():
        assert np.array_equal(dist.rule.state_dict()[key], value), key


def test_transport_bytes_equal_the_ledgers(int8_runs: dict[str, Path]) -> None:
    """The bytes the transport counted are the ledger's, and both are the formula's (int8: B = 4 + P)."""
    model = load(int8_runs["dist"], INT8_HP)
    p, ledger = model.n_params, model.communication
    rows = read_rows(int8_runs["dist"] / "traffic.csv")
    assert [int(r["bytes_up"]) for r in rows] == _bytes_formula(rows, 4 + p)
    assert sum(int(r["bytes_up"]) - M * REPORT_NBYTES for r in rows) == ledger.bytes_uploaded
    assert ledger.bytes_uploaded == ledger.total_uploads * (4 + p) and ledger.bytes_per_upload == 4 + p
    # the HEADER carries the adaptive rule's state: R = D (movement) + M (clocks) + D·M (ring) + 4 (budget) + 1
    rule_size = model.D + M + model.D * M + 5
    assert model.rule.state_size == rule_size
    assert [int(r["bytes_down"]) for r in rows] == [M * header_nbytes(p, rule_size)] * ITERATIONS


def test_simulated_int4_bytes_and_resume_with_residuals(tmp_path: Path) -> None:
    """int4 without error feedback (the residuals matter to every upload): stop after 3 iterations, resume (each
    learner's residual comes back in its RESTORE), and end exactly where the straight run ends."""
    straight = simulate(config_for("lapg", tmp_path / "straight", hp=INT4_HP))
    simulate(config_for("lapg", tmp_path / "resumed", hp=INT4_HP), stop_after=3)
    resumed = simulate(config_for("lapg", tmp_path / "resumed", hp=INT4_HP, resume=True))
    assert th.equal(resumed.controller.model.parameter_vector(), straight.controller.model.parameter_vector())
    assert masks(read_rows(tmp_path / "resumed" / "traffic.csv")) == masks(read_rows(tmp_path / "straight" /
                                                                                   "traffic.csv"))
    for m, learner in enumerate(resumed.learners):
        ours, theirs = learner.model.rule.codec_state, straight.learners[m].model.rule.codec_state
        assert th.equal(ours.residual, theirs.residual) and th.equal(ours.encoded, theirs.encoded)
        assert float(ours.residual.abs().max()) > 0
    rows = read_rows(tmp_path / "straight" / "traffic.csv")
    p = straight.controller.n_params
    assert [int(r["bytes_up"]) for r in rows] == _bytes_formula(rows, 4 + (p + 1) // 2)
    assert straight.controller.model.communication.bytes_uploaded == sum(
        int(r["bytes_up"]) - M * REPORT_NBYTES for r in rows)


def test_wire_decodes_payloads_and_refuses_malformed_ones() -> None:
    codec = UploadCodec("int8", "deterministic")
    wire = Wire(MessageAuth(b"0123456789abcdef0123"), 5, 0, th.float32, N_STEPS, codec=codec)
    x = th.tensor([0.5, -1.0, 0.25, 0.0, 0.125])
    encoded = codec.encode(x)
    sealed = wire.seal_payload(codec.decode(encoded, 5), encoded, 1, 0 + 3)
    assert sealed.numel() == wire.payload_nbytes == 4 + 5 + 32
    assert th.equal(wire.open_payload(sealed, 1, 3), codec.decode(encoded, 5))
    bad = encoded.clone()
    bad[4] = 0x80  # the int8 code −128 is outside [−127, 127]
    with pytest.raises(MessageError, match="PAYLOAD: an int8 upload holds a code outside"):
        wire.open_payload(wire.seal_payload(x, bad, 1, 3), 1, 3)
    with pytest.raises(MessageError, match="PAYLOAD has shape"):
        wire.open_payload(sealed[:-1], 1, 3)
    with pytest.raises(ValueError, match="needs the encoded upload"):
        wire.seal_payload(x, None, 1, 3)
    assert TAG_PAYLOAD == 4
