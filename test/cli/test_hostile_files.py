"""Hostile input files: every one is a one-line error with exit 2 within bounded time and memory.

Every case runs ``marsupial-deploy evaluate`` in one child process (one run per file) with an
address-space limit and a timeout per run, so a reader that blows up (a YAML bomb quoted by repr(),
/dev/zero read whole, a FIFO that blocks) fails the test instead of the machine.
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest
from child_runs import Run, run_in_child

MAX_BYTES = 16 * 1024 * 1024  # io.files.MAX_BYTES (checked below)
MEMORY = 3 * 1024**3  # address space of the child (the interpreter with numpy/scipy needs ~1 GB)
TIMEOUT = 60  # seconds per file
GOOD = {
    "name": "demo",
    "carriers": "[r1, r2]",
    "passengers": "1",
    "stages": "3",
    "prior": "{family: poisson, lam: 4.0}",
}
BOMB_FIELDS = ["name", "carriers", "stages", "overlaps", "positions"]
DEVICES = ["/dev/zero", "/dev/urandom"]


def bomb(levels: int = 9) -> str:
    """A billion-laughs value (9 levels of 9 aliases: 9**9 leaves) as a YAML flow list."""
    parts = ['&l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    parts += [f"&l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "[" + ", ".join(parts) + "]"


def scenario_text(**fields: str) -> str:
    data = dict(GOOD, **fields)
    return "".join(f"{k}: {v}\n" for k, v in data.items())


def hostile_files(root: Path) -> dict[str, Path | str]:
    """Every hostile input of this module, by case name."""
    files: dict[str, Path | str] = {}
    for field in BOMB_FIELDS:
        (root / field).mkdir()
        files[f"bomb:{field}"] = root / field / "bomb.yaml"
        files[f"bomb:{field}"].write_text(scenario_text(**{field: bomb()}))  # type: ignore[union-attr]
    files["deep_yaml"] = root / "deep.yaml"
    files["deep_yaml"].write_text(scenario_text(name="[" * 2000 + "]" * 2000))
    files["deep_json"] = root / "deep.json"
    files["deep_json"].write_text('{"name": ' + "[" * 100_000 + "]" * 100_000 + "}")
    for device in DEVICES:
        files[device] = device
    # nobody ever writes: a reader that opens it blocking waits for ever (the timeout fails the test)
    files["fifo"] = root / "scenario.yaml"
    os.mkfifo(files["fifo"])
    (root / "dir").mkdir()
    files["directory"] = root / "dir"
    files["big"] = root / "big.yaml"
    with files["big"].open("w") as fh:
        fh.write(scenario_text())
        fh.write("# " + "x" * (MAX_BYTES + 10) + "\n")
    files["long"] = root / "long.yaml"
    files["long"].write_text(scenario_text(name="[" + ", ".join(["x" * 50] * 2000) + "]"))
    return files


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory) -> dict[str, tuple[str, Run | None]]:
    """`marsupial-deploy evaluate FILE` on every hostile file, all in one memory-limited child
    process, each run with its own timeout: {case: (path, run or None when it timed out)}."""
    files = hostile_files(tmp_path_factory.mktemp("hostile"))
    runs = run_in_child(
        [["marsupial-deploy", "evaluate", str(p), "-a", "ssap", "--trials", "1"] for p in files.values()],
        timeout=TIMEOUT,
        memory=MEMORY,
    )
    return {case: (str(path), run) for (case, path), run in zip(files.items(), runs, strict=True)}


def evaluate(evaluated: dict, case: str) -> Run:
    path, run = evaluated[case]
    if run is None:
        pytest.fail(f"evaluate {path} did not finish within {TIMEOUT} s")
    return run


def assert_one_line(proc: Run, *needles: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-500:])
    assert "\n" not in err and "Traceback" not in err, err[-500:]
    assert len(err) < 400, err[:500]
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize("field", BOMB_FIELDS)
def test_a_yaml_bomb_in_any_field_is_one_line(evaluated, field) -> None:
    assert_one_line(evaluate(evaluated, f"bomb:{field}"), "bomb.yaml", "aliases")


def test_deep_yaml_nesting_is_one_line(evaluated) -> None:
    assert_one_line(evaluate(evaluated, "deep_yaml"), "deep.yaml", "nested more than")


def test_deep_json_nesting_is_one_line(evaluated) -> None:
    assert_one_line(evaluate(evaluated, "deep_json"), "deep.json", "nested 100001 levels deep")


@pytest.mark.parametrize("device", DEVICES)
def test_a_device_is_refused_in_one_line(evaluated, device) -> None:
    assert_one_line(evaluate(evaluated, device), device, "character device, not a regular file")


def test_a_fifo_is_refused_without_blocking(evaluated) -> None:
    assert_one_line(evaluate(evaluated, "fifo"), "scenario.yaml", "FIFO, not a regular file")


def test_a_directory_is_refused_in_one_line(evaluated) -> None:
    assert_one_line(evaluate(evaluated, "directory"), "directory, not a regular file")


def test_a_file_beyond_the_size_cap_is_refused(evaluated) -> None:
    assert_one_line(evaluate(evaluated, "big"), "big.yaml", f"more than the limit of {MAX_BYTES}")


def test_error_messages_quote_only_a_prefix(evaluated) -> None:
    proc = evaluate(evaluated, "long")
    assert_one_line(proc, "name: must be a string")
    assert len(proc.stderr) < 250


# ---------------------------------------------------------------------------- the reader itself
# (imported per test, so the file-level cases above also run against a tree without io.files)


def test_the_documented_limits() -> None:
    from marsupial_deploy_ros.io import files

    assert (files.MAX_BYTES, files.MAX_DEPTH, files.MAX_ALIASES) == (MAX_BYTES, 64, 64)


def test_brief_is_bounded_on_shared_and_huge_values() -> None:
    from marsupial_deploy_ros.io import files
    from marsupial_deploy_ros.io.files import brief

    shared: list = ["lol"] * 9
    for _ in range(30):  # 9**30 leaves if expanded
        shared = [shared] * 9
    calls = 0

    def count(frame, event, arg) -> None:
        nonlocal calls
        calls += event == "call"

    sys.setprofile(count)  # work counted in calls, not timed: the same on a loaded machine
    try:
        text = brief(shared)
    finally:
        sys.setprofile(None)
    assert len(text) <= files.BRIEF_CHARS
    assert calls < 2000  # a prefix of at most 4 items x 3 levels; expanding it: ~9**30 calls
    assert len(brief("x" * 10**7)) <= files.BRIEF_CHARS
    assert brief(10**5000)  # beyond the interpreter's int -> str digit limit: still a quotation


def test_yaml_limits() -> None:
    from marsupial_deploy_ros.io.files import FileError, load_yaml

    with pytest.raises(FileError, match="more than 64 aliases"):
        load_yaml("a: &a 1\nb: [" + ", ".join(["*a"] * 65) + "]\n")
    load_yaml("a: &a 1\nb: [" + ", ".join(["*a"] * 64) + "]\n")  # within the budget
    with pytest.raises(FileError, match="recursive alias"):
        load_yaml("a: &a [1, *a]\n")
    with pytest.raises(FileError, match="line 2: duplicate key 'a'"):
        load_yaml("a: 1\na: 2\n")
    # depth through aliases counts too: 8 anchors each nesting the previous one 10 levels deeper
    text = "a0: &a0 1\n" + "".join(f"a{i}: &a{i} {'[' * 10}*a{i - 1}{']' * 10}\n" for i in range(1, 8))
    with pytest.raises(FileError, match="nested more than 64 levels"):
        load_yaml(text)
    assert load_yaml("x: &b [1, 2]\ny: *b\n<<: {z: 3}\n") == {"x": [1, 2], "y": [1, 2], "z": 3}
    with pytest.raises(FileError, match="invalid YAML"):
        load_yaml("x: " + "1" * 5000)  # an integer beyond the digit limit: one line, no traceback


def test_json_limits() -> None:
    from marsupial_deploy_ros.io.files import FileError, load_json

    assert load_json('{"a": "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[["}') == {
        "a": "[" * 66
    }
    with pytest.raises(FileError, match="nested 65 levels deep"):
        load_json("[" * 65 + "]" * 65)
    with pytest.raises(FileError, match="invalid JSON"):
        load_json("1" * 5000)


def test_a_path_swapped_for_a_fifo_after_the_stat_does_not_block(tmp_path, monkeypatch) -> None:
    from marsupial_deploy_ros.io import files

    path = tmp_path / "swap.yaml"
    path.write_text("a: 1\n")
    real_open = os.open

    def swap_then_open(p, flags, *args):
        if str(p) == str(path):
            os.unlink(path)
            os.mkfifo(path)
        return real_open(p, flags, *args)

    monkeypatch.setattr(files.os, "open", swap_then_open)
    result: list = []
    worker = threading.Thread(target=lambda: result.append(_read(path)), daemon=True)
    worker.start()
    worker.join(10.0)
    assert not worker.is_alive(), "read_bytes blocked on a FIFO"
    assert "FIFO, not a regular file" in result[0]


def _read(path) -> str:
    from marsupial_deploy_ros.io.files import FileError, read_bytes

    try:
        read_bytes(path, "scenario file")
    except FileError as exc:
        return str(exc)
    return "read"
