"""Opening a model file you were sent (issue 22, items 1, 2 and 5): no code from it runs unless ``trusted=True`` /
``--trust-file``; every corrupt file of the hostile-input review (``tests/corrupt_files.py``) is one ``ValueError``
line naming the file and the field; the files of earlier releases (tests/golden/files) load without opting in."""

from __future__ import annotations

import base64
import json
import os
import pickle
import re
import shutil
import warnings
import zipfile
from pathlib import Path

import pytest

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.model_file import ALLOWED, safe_unpickle
from tests.corrupt_files import KINDS, Marker, generate, make_good_file
from tests.golden import traces as golden


@pytest.fixture(scope="module")
def corrupt(tmp_path_factory) -> dict[str, Path]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return generate(tmp_path_factory.mktemp("corrupt"))


@pytest.fixture(scope="module")
def good(corrupt) -> Path:
    return next(iter(corrupt.values())).parent / "good.zip"


def crafted(source: Path, target: Path, marker: Path, key: str = "learning_rate") -> Path:
    """``source`` with ``data[key]`` replaced by a pickle that creates ``marker`` when unpickled."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    data[key] = {":type:": "<class 'function'>",
                 ":serialized:": base64.b64encode(pickle.dumps(Marker(str(marker)))).decode()}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(target, "w") as archive:
        for name, raw in members.items():
            archive.writestr(name, raw)
    return target


# ---------------------------------------------------------------------------------------- item 1: safe loading
@pytest.mark.parametrize("version", [3, 2])
@pytest.mark.parametrize("key", ["learning_rate", "policy_class", "rule", "observation_space", "communication"])
@pytest.mark.parametrize("model_class", [LAPG, DistPG])
def test_crafted_pickle_in_model_zip_writes_no_marker(model_class, key: str, version: int, tmp_path: Path) -> None:
    """Version 3 (plain data): any pickle is refused unread; version 2: the allow-list unpickler refuses it."""
    source = make_good_file(tmp_path / "good.zip", algo=model_class.__name__.lower(), version=version)
    marker = tmp_path / "PWNED"
    path = crafted(source, tmp_path / "evil.zip", marker, key)
    with pytest.raises(ValueError) as refused:
        model_class.load(path)
    message = str(refused.value)
    assert "\n" not in message and "evil.zip" in message and f"data[{key!r}]" in message
    assert "trusted=True" in message and "open" in message
    assert bool(re.search(r"is a pickle \(naming (builtins|io).open\)", message)) == (version == 3), message
    assert not marker.exists()
    # the opt-in is SB3's behaviour: the pickle runs (which is what the test above would detect)
    try:
        model_class.load(path, trusted=True)
    except Exception:  # noqa: BLE001, S110 - the entry is a file object now: whatever the load makes of it
        pass
    assert marker.exists()


def test_crafted_checkpoint_writes_no_marker_on_train_resume(tmp_path: Path, capsys) -> None:
    from sb3_lapg.cli import main

    conf = tmp_path / "conf.yml"
    conf.write_text("CartPole-v1:\n  n_envs: 2\n  n_timesteps: 64\n  n_steps: 16\n  policy_kwargs: {net_arch: [8]}\n")
    argv = ["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path / "logs"),
            "--log-every", "0"]
    assert main(argv) == 0
    run = next((tmp_path / "logs").rglob("seed0"))
    model = next(p for p in run.iterdir() if p.suffix == ".zip")
    marker = tmp_path / "PWNED"
    crafted(model, model, marker)
    for other in run.iterdir():  # the crafted file is the newest one --resume reads
        if other.suffix == ".zip" and other != model:
            other.unlink()
    capsys.readouterr()
    assert main([*argv, "-n", "128", "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "--trust-file" in err, err
    assert not marker.exists()
    main([*argv, "-n", "128", "--resume", "--trust-file"])
    assert marker.exists()


def test_crafted_checkpoint_writes_no_marker_on_torchrun_restart(tmp_path: Path, capsys) -> None:
    from sb3_lapg.torchrun.cli import main

    logdir = tmp_path / "run"
    shutil.copytree(os.path.join(golden.FILES, "torchrun", "ckpt-lapg-default"), logdir)
    marker = tmp_path / "PWNED"
    crafted(logdir / "checkpoint.zip", logdir / "checkpoint.zip", marker)
    argv = ["--algo", "lapg", "--env", "CartPole-v1", "--n-learners", "2", "-n", str(2 * 64 * 6), "--seed", "3",
            "-params", "n_steps:64", "-f", str(logdir), "--simulate", "--resume"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--trust-file" in err and "checkpoint.zip" in err, err
    assert not marker.exists()


@pytest.mark.parametrize("path", sorted(
    [os.path.join(golden.FILES, f) for f in os.listdir(golden.FILES) if f.endswith(".zip")]
    + [os.path.join(golden.FILES, "torchrun", d, "checkpoint.zip") for d in os.listdir(
        os.path.join(golden.FILES, "torchrun"))]), ids=os.path.basename)
def test_files_of_earlier_releases_load_without_trusted(path: str) -> None:
    """Every fixture of tests/golden/files opens by default (their continuation is bit-identical: test_golden)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    algorithm = DistPG if data.get("algorithm") == "DistPG" else LAPG
    model = algorithm.load(path)
    assert model.communication.n_iterations > 0


def test_the_classes_a_config_may_name_are_those_a_file_may_name() -> None:
    from sb3_lapg.common.model_file import POLICY_KWARGS_CLASSES
    from sb3_lapg.config import ACTIVATIONS, OPTIMIZERS

    assert set(POLICY_KWARGS_CLASSES) == {*ACTIVATIONS.values(), *OPTIMIZERS.values()}


def test_the_allow_list_names_no_callable_that_runs_code() -> None:
    """What a pickle may name: classes of data and numpy's reconstructors; no builtin that evaluates, imports,
    opens or runs anything."""
    dangerous = {"eval", "exec", "open", "compile", "__import__", "getattr", "system", "popen", "load", "loads"}
    assert not {name for _, name in ALLOWED} & dangerous
    for payload in (pickle.dumps(os.system), pickle.dumps(getattr), pickle.dumps(Marker("/nonexistent"))):
        with pytest.raises(Exception, match="builtins|posix|os|io"):
            safe_unpickle(payload)


# ---------------------------------------------------------------------------------------- item 2: corrupt files
def test_the_generator_keeps_the_kinds_of_the_review() -> None:
    assert len(KINDS) >= 46


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_corrupt_file_is_one_value_error_line_naming_file_and_field(kind: str, corrupt: dict[str, Path]) -> None:
    path = corrupt[kind]
    loader = {"LAPG": LAPG, "DistPG": DistPG}[KINDS[kind].loader]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError) as refused:
            loader.load(path)
    message = str(refused.value)
    assert "\n" not in message and path.name in message, message
    assert re.search(KINDS[kind].names, message), message
    assert not path.with_suffix(".marker").exists()


def test_the_good_file_of_the_generator_loads(good: Path) -> None:
    assert LAPG.load(good).communication.n_iterations == 2


def test_trusted_must_be_a_bool(good: Path) -> None:
    with pytest.raises(ValueError, match="trusted must be True or False"):
        LAPG.load(good, trusted="yes")
