"""The simulation runs the distributed loops themselves: :func:`simulate` drives the unchanged ``ControllerLoop`` and
one ``LearnerLoop`` per learner over the in-process network, its fault injection is a transport fault (a cut link,
seen by the controller as a dead learner), and a learner's error reaches the caller."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch as th

from sb3_lapg.torchrun import runner, simulate
from sb3_lapg.torchrun.loopback import LoopbackNetwork, SerialLearner
from sb3_lapg.torchrun.protocol import TAG_HEADER, receive_buffer
from sb3_lapg.torchrun.runlog import read_rows
from sb3_lapg.torchrun.transport import PeerLost
from tests.test_distributed import ITERATIONS, LAPG_HP, M, config_for


def test_simulation_is_the_distributed_loops(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every iteration goes through ControllerLoop.exchange, every learner through LearnerLoop.run, and each loop
    ends at the controller's STOP with status 0."""
    calls = {"exchange": 0, "run": 0}
    exchange, run = runner.ControllerLoop.exchange, runner.LearnerLoop.run

    def counted_exchange(self, header):  # type: ignore[no-untyped-def]
        calls["exchange"] += 1
        return exchange(self, header)

    def counted_run(self):  # type: ignore[no-untyped-def]
        calls["run"] += 1
        return run(self)

    monkeypatch.setattr(runner.ControllerLoop, "exchange", counted_exchange)
    monkeypatch.setattr(runner.LearnerLoop, "run", counted_run)
    result = simulate(config_for("lapg", tmp_path, LAPG_HP))
    assert calls == {"exchange": ITERATIONS, "run": M}
    assert result.exits == [0] * M
    assert len(result.results) == len(result.traffic) == ITERATIONS
    # STOP is sent after the last iteration's traffic was recorded: the CSV holds the iterations only
    assert [int(r["bytes_down"]) for r in read_rows(tmp_path / "traffic.csv")] == [
        t.bytes_down for t in result.traffic]


def test_a_cut_link_is_a_dead_learner(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """``lose={1: 3}``: the controller finds learner 1 gone before iteration 3, says so once, sends it nothing more
    and keeps its last upload; learner 1's loop exits 1 having lost the controller."""
    simulate(config_for("lapg", tmp_path / "straight", LAPG_HP))
    capfd.readouterr()
    cut = simulate(config_for("lapg", tmp_path / "cut", LAPG_HP), lose={1: 3})
    err = capfd.readouterr().err
    assert err.count("learner 1 (rank 2) is gone") == 1, err
    assert cut.exits[0] == 0
    assert isinstance(cut.exits[1], runner.LearnerExit) and cut.exits[1].code == 1
    rows = read_rows(tmp_path / "cut" / "traffic.csv")
    assert [r["missed_mask"] for r in rows] == ["00", "00"] + ["01"] * (ITERATIONS - 2)
    straight_rows = read_rows(tmp_path / "straight" / "traffic.csv")
    # from iteration 3 only learner 0 is sent a HEADER: half the downlink of the straight run
    assert [int(r["bytes_down"]) for r in rows[2:]] == [int(r["bytes_down"]) // 2 for r in straight_rows[2:]]
    model = cut.controller.model
    # learner 1's lagged gradient is the one it had after iteration 2
    two = simulate(config_for("lapg", tmp_path / "two", LAPG_HP), stop_after=2)
    assert th.equal(model.lagged_gradients[1], two.controller.model.lagged_gradients[1])
    assert bool(th.isfinite(model.parameter_vector()).all())


def test_a_learner_error_reaches_the_caller(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A learner that raises stops the simulation after the iteration in which it did; simulate re-raises it."""
    step = SerialLearner.step

    def failing(self, header):  # type: ignore[no-untyped-def]
        if self.learner == 1 and header.iteration == 2:
            raise RuntimeError("learner bug")
        return step(self, header)

    monkeypatch.setattr(SerialLearner, "step", failing)
    with pytest.raises(RuntimeError, match="learner bug"):
        simulate(config_for("lapg", tmp_path, LAPG_HP))
    assert len(read_rows(tmp_path / "traffic.csv")) == 2


def test_invalid_fault_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"lose=\{5: 1\} is invalid"):
        simulate(config_for("lapg", tmp_path, LAPG_HP), lose={5: 1})


def test_cut_fails_pending_and_later_operations() -> None:
    """As a dead peer under gloo: a posted receive fails at once, a later one and a send fail too."""
    network = LoopbackNetwork()
    controller, learner = network.transport(0), network.transport(1)
    pending = learner.recv(receive_buffer(8), 0, TAG_HEADER)
    network.cut(1)
    assert pending.done.is_set()
    with pytest.raises(PeerLost):
        learner.complete(pending)
    with pytest.raises(PeerLost):
        controller.complete(controller.recv(receive_buffer(8), 1, TAG_HEADER))
    assert controller.send(th.zeros(2), 1, TAG_HEADER).error is not None
