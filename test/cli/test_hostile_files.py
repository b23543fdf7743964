"""Hostile input files: every one is a one-line error with exit 2 within bounded time and memory.

Each case runs ``marsupial-deploy evaluate`` in a child process with an address-space limit and a
timeout, so a reader that blows up (a YAML bomb quoted by repr(), /dev/zero read whole, a FIFO that
blocks) fails the test instead of the machine.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time

import pytest

RUN = "import sys; from marsupial_deploy_ros.cli import main; sys.exit(main(sys.argv[1:]))"
MAX_BYTES = 16 * 1024 * 1024  # io.files.MAX_BYTES (checked below)
MEMORY = 3 * 1024**3  # address space of the child (the interpreter with numpy/scipy needs ~1 GB)
GOOD = {
    "name": "demo",
    "carriers": "[r1, r2]",
    "passengers": "1",
    "stages": "3",
    "prior": "{family: poisson, lam: 4.0}",
}


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


def evaluate(path: os.PathLike | str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    try:
        return subprocess.run(
            [sys.executable, "-c", RUN, "evaluate", str(path), "-a", "ssap", "--trials", "1"],
            capture_output=True,
            text=True,
            timeout=timeout,
            preexec_fn=_limit,
            env=env,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"evaluate {path} did not finish within {timeout} s")


def assert_one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-500:])
    assert "\n" not in err and "Traceback" not in err, err[-500:]
    assert len(err) < 400, err[:500]
    for needle in needles:
        assert needle in err, err


def bomb(levels: int = 9) -> str:
    """A billion-laughs value (9 levels of 9 aliases: 9**9 leaves) as a YAML flow list."""
    parts = ['&l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    parts += [f"&l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "[" + ", ".join(parts) + "]"


def scenario_text(**fields: str) -> str:
    data = dict(GOOD, **fields)
    return "".join(f"{k}: {v}\n" for k, v in data.items())


@pytest.mark.parametrize("field", ["name", "carriers", "stages", "overlaps", "positions"])
def test_a_yaml_bomb_in_any_field_is_one_line(tmp_path, field) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(scenario_text(**{field: bomb()}))
    assert_one_line(evaluate(path), "bomb.yaml", "aliases")


def test_deep_yaml_nesting_is_one_line(tmp_path) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text(scenario_text(name="[" * 2000 + "]" * 2000))
    assert_one_line(evaluate(path), "deep.yaml", "nested more than")


def test_deep_json_nesting_is_one_line(tmp_path) -> None:
    path = tmp_path / "deep.json"
    path.write_text('{"name": ' + "[" * 100_000 + "]" * 100_000 + "}")
    assert_one_line(evaluate(path), "deep.json", "nested 100001 levels deep")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_is_refused_in_one_line(device) -> None:
    assert_one_line(evaluate(device), device, "character device, not a regular file")


def test_a_fifo_is_refused_without_blocking(tmp_path) -> None:
    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    # nobody ever writes: a reader that opens it blocking waits for ever (the timeout fails the test)
    assert_one_line(evaluate(fifo, timeout=60.0), "scenario.yaml", "FIFO, not a regular file")


def test_a_directory_is_refused_in_one_line(tmp_path) -> None:
    assert_one_line(evaluate(tmp_path), "directory, not a regular file")


def test_a_file_beyond_the_size_cap_is_refused(tmp_path) -> None:
    path = tmp_path / "big.yaml"
    with path.open("w") as fh:
        fh.write(scenario_text())
        fh.write("# " + "x" * (MAX_BYTES + 10) + "\n")
    assert_one_line(evaluate(path), "big.yaml", f"more than the limit of {MAX_BYTES}")


def test_error_messages_quote_only_a_prefix(tmp_path) -> None:
    path = tmp_path / "long.yaml"
    path.write_text(scenario_text(name="[" + ", ".join(["x" * 50] * 2000) + "]"))
    proc = evaluate(path)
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
    start = time.perf_counter()
    text = brief(shared)
    assert len(text) <= files.BRIEF_CHARS and time.perf_counter() - start < 1.0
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
