"""Every Python and ``sb3-lapg`` snippet of the README and docs/ runs, as a user would paste it.

Each file's snippets run in order in a fresh folder (holding a copy of ``zoo_configs/``), so a ``report`` after a
``compare`` reads what the ``compare`` wrote. Budgets are cut to one iteration (``learn`` is capped, ``-n`` becomes
1 on the command line, and ``--seed`` keeps its first two seeds), which checks that the snippet runs as written,
not what it learns; the figures the docs quote come from the benchmark scripts. A file whose snippets read what
RL Zoo or torchrun wrote gets those folders first, from the real writers (:data:`SETUP`). Lines for other
programs (``python -m sb3_lapg.zoo``, ``torchrun``, ``pip``, ``make``, the benchmark and experiment scripts) are
run by the tests named in
:data:`ELSEWHERE`; a snippet that cannot run alone is listed in :data:`NOT_ALONE` with the reason, and the test
fails if one of these lists names a snippet that no longer exists.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import textwrap
import warnings
from pathlib import Path

import pytest

from sb3_lapg.cli import main
from sb3_lapg.common.base_class import AggregatedPolicyGradient

REPO = Path(__file__).resolve().parents[1]
FILES = ["README.md", *sorted(str(p.relative_to(REPO)) for p in (REPO / "docs").glob("*.md"))]
BLOCK = re.compile(r"^([ \t]*)```(python|bash)\n(.*?)^\1```", re.S | re.M)  # also indented, in a list item
#: command-line programs whose lines the named tests run (in a fresh venv or with several processes)
ELSEWHERE = {
    "python -m sb3_lapg.zoo": "tests/test_wheel.py::test_zoo_every_verb_the_docs_show, tests/test_zoo.py",
    "torchrun": "tests/test_distributed.py",
    "pip": "tests/test_wheel.py",
    "make": "the Makefile (make demo: tests/test_cli.py's demo test)",
    "python benchmarks/": "the benchmark scripts themselves (docs/benchmarks.md)",
    "python experiments/": "experiments/reproduce_paper.py --smoke (tests/test_paper_configs.py)",
    "python -m sphinx": "the docs build",
    "tensorboard": "TensorBoard itself",
    "OUT=": "a shell variable of the benchmark lines after it",
    "RULES=": "a shell variable of the benchmark lines after it",
}
#: (file, first line of the snippet): why it cannot run on its own
NOT_ALONE = {
    ("docs/zoo.md", "from stable_baselines3.common.evaluation import evaluate_policy"):
        "loads the model that the zoo.md train line before it writes (rl_zoo3 with the user's my_configs/)",
}
def _sources(folder: Path) -> None:
    from tests.result_sources import write_callback_csv, write_torchrun, write_zoo

    write_callback_csv(folder / "runs" / "comm.csv")
    write_zoo(folder / "logs" / "zoo")
    write_torchrun(folder / "logs" / "dist")


#: file: what its snippets read that other programs write (``python -m sb3_lapg.zoo train``, ``torchrun``)
SETUP = {"docs/cli.md": _sources}
#: names a fragment of train() uses, defined as train() has them
FRAGMENT_PRELUDE = """
from stable_baselines3.common.env_util import make_vec_env
from sb3_lapg import LAPG
from sb3_lapg.common.rounds import Uploads
model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=50, seed=0)
model.learn(100)
model.collect_round()
progress_remaining, first_iteration = 0.5, False
anchors = model.anchor_parameters if model.rule.needs_anchor_gradient(first_iteration) else None
"""
FRAGMENTS = {("docs/algorithms.md", "alpha = model.set_round_learning_rate(progress_remaining)")}


def snippets(name: str) -> list[tuple[str, str]]:
    text = (REPO / name).read_text(encoding="utf-8")
    return [(m.group(2), textwrap.dedent(m.group(3))) for m in BLOCK.finditer(text)]


def first_line(code: str) -> str:
    return next(line.strip() for line in code.splitlines() if line.strip()).split("  #")[0].strip()


def commands(code: str) -> list[str]:
    """The lines of a bash snippet, continuation lines joined, comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", code)
    lines = [line.split(" #")[0].strip() for line in joined.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def small_budget(argv: list[str]) -> list[str]:
    """``-n``/``--n-timesteps`` set to 1 (one iteration per run), ``--seed`` to its first two values."""
    out, skip, seeds = [], False, 0
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in ("-n", "--n-timesteps") and argv[0] in ("train", "compare"):
            skip = True
            continue
        seeds = 1 if arg == "--seed" else (seeds + 1 if seeds and arg.isdigit() else 0)
        if seeds > 3:  # "--seed", then two seeds kept
            continue
        out.append(arg)
    return out + (["-n", "1"] if argv[0] in ("train", "compare") else [])


@pytest.fixture
def capped(monkeypatch):
    """``learn`` capped at one iteration."""
    original = AggregatedPolicyGradient.learn

    def learn(self, total_timesteps, *args, **kwargs):
        return original(self, min(int(total_timesteps), self.n_envs * self.n_steps), *args, **kwargs)

    monkeypatch.setattr(AggregatedPolicyGradient, "learn", learn)


@pytest.mark.parametrize("name", [f for f in FILES if snippets(f)])
def test_every_snippet_runs(name: str, tmp_path, monkeypatch, capped, capsys) -> None:
    shutil.copytree(REPO / "zoo_configs", tmp_path / "zoo_configs")
    monkeypatch.chdir(tmp_path)
    if name in SETUP:
        SETUP[name](tmp_path)
    for lang, code in snippets(name):
        key = (name, first_line(code))
        if key in NOT_ALONE:
            continue
        if lang == "python":
            source = (FRAGMENT_PRELUDE if key in FRAGMENTS else "") + code
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # short budgets: truncated-episode notes
                exec(compile(source, f"{name}:{first_line(code)[:40]}", "exec"), {"__name__": "__snippet__"})
            continue
        for line in commands(code):
            if line.startswith("sb3-lapg "):
                argv = small_budget(shlex.split(line)[1:])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    status = main(argv)
                assert status == 0, f"{name}: {line}\n{capsys.readouterr().err[-2000:]}"
            else:
                assert any(line.startswith(prefix) for prefix in ELSEWHERE), f"{name}: who runs {line!r}?"


def test_the_exception_lists_name_existing_snippets() -> None:
    found = {(name, first_line(code)) for name in FILES for _, code in snippets(name)}
    assert set(NOT_ALONE) <= found and FRAGMENTS <= found


def test_every_report_and_plot_source_is_in_the_docs() -> None:
    """docs/cli.md shows ``report`` and ``plot`` on each of the four sources the results reader knows."""
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    for source in ("sb3-lapg", "communication-csv", "rl-zoo", "torchrun"):
        assert f"`{source}`" in text, source
    assert os.path.exists(REPO / "tests" / "test_results.py")  # where each source is read, reported and plotted
