"""The one bounded reader for every file the package opens (scenarios, params, value files, journals).

* Only regular files: a FIFO, device, socket or directory is refused in one line, checked with
  ``os.stat`` before opening and again (``fstat``) on the descriptor, which is opened ``O_NONBLOCK``
  so a path swapped for a FIFO in between cannot block.
* At most `MAX_BYTES` per file (a clear message names the size and the limit).
* YAML through a SafeLoader subclass that refuses nesting deeper than `MAX_DEPTH`, more than
  `MAX_ALIASES` alias uses or aliases expanding to more than `MAX_ALIAS_NODES` nodes in all (a
  "billion laughs" file), recursive aliases and duplicate mapping keys.
* JSON with the same depth limit, checked before parsing.
* No integer beyond float64's range (about 1.8e308) in a parsed document: it is refused naming its
  path in the document (``prior.lam``): every number the package reads is used as a float.
* Error messages quote a value through `brief`: a short prefix, never a whole ``repr()``.

Every failure is a one-line `FileError` naming the path (or what the text is).
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.errors import brief

MAX_BYTES = 16 * 1024 * 1024  # per file
MAX_DEPTH = 64  # nesting of YAML/JSON collections
MAX_ALIASES = 64  # YAML alias uses per document
MAX_ALIAS_NODES = 100_000  # nodes YAML aliases may expand to, in all
BRIEF_CHARS = 60  # longest quoted value in an error message (planning.errors.brief)

_CHUNK = 1 << 20


class FileError(ValueError):
    """A file (or a structured text) cannot be used; the one-line message names the path and why."""


def _clip(text: str, limit: int = 100) -> str:
    """A library's error text on one line, at most `limit` characters (not quoted)."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------------------------------- files

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _check_regular(p: Path, mode: int, what: str) -> None:
    if stat.S_ISREG(mode):
        return
    kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
    raise FileError(f"{p}: {what} is {kind}, not a regular file") from None


def check_file(path: str | os.PathLike[str], what: str = "file") -> os.stat_result | None:
    """stat of `path` if it is a regular file, None if it does not exist; FileError otherwise."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise FileError(f"{p}: cannot read {what} ({exc.strerror})") from None
    _check_regular(p, st.st_mode, what)
    return st


def read_bytes(path: str | os.PathLike[str], what: str = "file", limit: int = MAX_BYTES) -> bytes:
    """The bytes of a regular file of at most `limit` bytes; one-line FileError otherwise."""
    p = Path(path)
    st = check_file(p, what)
    if st is None:
        raise FileError(f"{p}: no such {what}") from None
    if st.st_size > limit:
        raise FileError(f"{p}: {what} is {st.st_size} bytes, more than the limit of {limit}") from None
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise FileError(f"{p}: no such {what}") from None
    except OSError as exc:
        raise FileError(f"{p}: cannot read {what} ({exc.strerror})") from None
    try:
        _check_regular(p, os.fstat(fd).st_mode, what)  # swapped since the stat?
        chunks: list[bytes] = []
        size = 0
        while True:
            chunk = os.read(fd, _CHUNK)
            if not chunk:
                break
            size += len(chunk)
            if size > limit:  # grew since the stat
                raise FileError(f"{p}: {what} is more than the limit of {limit} bytes") from None
            chunks.append(chunk)
    except OSError as exc:
        raise FileError(f"{p}: cannot read {what} ({exc.strerror})") from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_text(path: str | os.PathLike[str], what: str = "file", limit: int = MAX_BYTES) -> str:
    """The UTF-8 text of a regular file (`read_bytes`); FileError when it is not UTF-8."""
    data = read_bytes(path, what, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileError(f"{Path(path)}: {what} is not UTF-8 text (byte {exc.start})") from None


def read_structured(path: str | os.PathLike[str], what: str = "file") -> Any:
    """Parsed content of a YAML or JSON file (JSON by the .json suffix), within every limit above."""
    p = Path(path)
    text = read_text(p, what)
    if p.suffix.lower() == ".json":
        return load_json(text, str(p))
    return load_yaml(text, str(p))


# ---------------------------------------------------------------------------------------------- numbers

_FLOAT_BITS = 1024  # an integer of fewer bits always converts to a float64
_JSON_LONG_DIGITS = re.compile(r"\d{309}")  # an integer beyond float64's range has >= 309 digits


class NumberError(FileError):
    """A document holds an integer float64 cannot hold; `path` locates it in the document."""

    def __init__(self, where: str, path: str, reason: str) -> None:
        super().__init__(f"{where}: {path}: {reason}" if path else f"{where}: {reason}")
        self.path = path
        self.reason = reason

    def under(self, field: str) -> str:
        """The message, its path under `field` (``prior.lam``, ``--hazard[0]``) instead of the text's name."""
        sep = "" if not self.path or self.path.startswith("[") else "."
        return f"{field}{sep}{self.path}: {self.reason}"


def beyond_float(value: Any) -> bool:
    """True for an integer (not a bool) that ``float()`` cannot convert (OverflowError)."""
    if not isinstance(value, int) or isinstance(value, bool) or value.bit_length() < _FLOAT_BITS:
        return False
    try:
        float(value)
    except OverflowError:
        return True
    return False


def _segment(key: Any) -> str:
    """A mapping key as one part of a document path (a short key as it is, else quoted by `brief`)."""
    return key if isinstance(key, str) and len(key) <= 30 and key.strip() == key else brief(key, 30)


def check_numbers(data: Any, where: str) -> Any:
    """`data` (a parsed YAML/JSON document) unless it holds an integer float64 cannot hold; then the
    one-line NumberError ``"<where>: <path>: number too large (<brief>, beyond float64)"``, the path
    naming the first such value in document order (``prior.lam``, ``observations[0][2]``).

    Shared (aliased) collections are visited once, so the work is bounded by the document's size.
    """
    seen: set[int] = set()
    stack: list[tuple[Any, str]] = [(data, "")]
    while stack:
        item, path = stack.pop()
        if beyond_float(item):
            raise NumberError(where, path, f"number too large ({brief(item)}, beyond float64)") from None
        if not isinstance(item, dict | list | tuple | set | frozenset) or id(item) in seen:
            continue
        seen.add(id(item))
        if isinstance(item, dict):
            pairs = [(f"{path}.{_segment(k)}" if path else _segment(k), k, v) for k, v in item.items()]
            stack.extend(x for name, k, v in reversed(pairs) for x in ((v, name), (k, name)))
        elif isinstance(item, set | frozenset):
            stack.extend((v, path) for v in item)
        else:
            stack.extend((v, f"{path}[{i}]") for i, v in reversed(list(enumerate(item))))
    return data


# ---------------------------------------------------------------------------------------------- JSON

_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


def nesting_depth(text: str) -> int:
    """Deepest bracket nesting ([ and {) of a JSON text, strings excluded."""
    bare = _JSON_STRING.sub("", text).encode("utf-8", "replace")
    b = np.frombuffer(bare, dtype=np.uint8)
    if b.size == 0:
        return 0
    step = ((b == ord("[")) | (b == ord("{"))).astype(np.int64) - ((b == ord("]")) | (b == ord("}")))
    return int(max(0, np.cumsum(step).max()))


def load_json(text: str, where: str = "JSON text", max_depth: int = MAX_DEPTH) -> Any:
    """json.loads with a nesting limit; FileError "<where>: invalid JSON at line L: ..." on errors."""
    depth = nesting_depth(text)
    if depth > max_depth:
        raise FileError(f"{where}: JSON nested {depth} levels deep (limit {max_depth})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileError(f"{where}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer beyond the digit limit
        raise FileError(f"{where}: invalid JSON: {_clip(str(exc))}") from None
    return check_numbers(data, where) if _JSON_LONG_DIGITS.search(text) else data


# ---------------------------------------------------------------------------------------------- YAML


def _yaml() -> Any:
    import yaml

    return yaml


class _Limit(Exception):
    """A bound of the YAML loader was hit (message and line)."""

    def __init__(self, message: str, mark: Any) -> None:
        super().__init__(message)
        self.line = None if mark is None else mark.line + 1


def _loader_class() -> type:
    yaml = _yaml()

    class BoundedLoader(yaml.SafeLoader):
        """SafeLoader with bounds on nesting depth and alias use, no recursive aliases or duplicate keys."""

        max_depth = MAX_DEPTH
        max_aliases = MAX_ALIASES
        max_alias_nodes = MAX_ALIAS_NODES

        def __init__(self, stream: Any) -> None:
            super().__init__(stream)
            self._depth = 0
            self._aliases = 0
            self._alias_nodes = 0
            self._open: list[Any] = []  # anchors of the collections being composed
            self._sizes: dict[int, tuple[int, int]] = {}

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent):
                self._aliases += 1
                if self._aliases > self.max_aliases:
                    raise _Limit(f"more than {self.max_aliases} aliases", event.start_mark)
                if event.anchor in self._open:
                    raise _Limit(f"recursive alias *{brief(event.anchor, 30)}", event.start_mark)
                target = self.anchors.get(event.anchor)
                if target is not None:
                    size, height = self._measure(target)
                    self._alias_nodes += size
                    if self._alias_nodes > self.max_alias_nodes:
                        raise _Limit(
                            f"aliases expand to more than {self.max_alias_nodes} nodes", event.start_mark
                        )
                    if self._depth + height > self.max_depth:
                        raise _Limit(f"nested more than {self.max_depth} levels deep", event.start_mark)
                return super().compose_node(parent, index)
            self._depth += 1
            if self._depth > self.max_depth:
                raise _Limit(f"nested more than {self.max_depth} levels deep", event.start_mark)
            anchor = getattr(event, "anchor", None)
            self._open.append(anchor)
            try:
                return super().compose_node(parent, index)
            finally:
                self._open.pop()
                self._depth -= 1

        def _measure(self, node: Any) -> tuple[int, int]:
            """(nodes, levels) of a composed node's subtree, a shared subtree counted where it occurs."""
            key = id(node)
            if key not in self._sizes:
                children: list[Any] = []
                if isinstance(node, yaml.SequenceNode):
                    children = list(node.value)
                elif isinstance(node, yaml.MappingNode):
                    children = [n for pair in node.value for n in pair]
                size, height = 1, 0
                for child in children:
                    s, h = self._measure(child)
                    size, height = min(size + s, self.max_alias_nodes + 1), max(height, h)
                self._sizes[key] = (size, height + 1 if children else 1)
            return self._sizes[key]

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                seen: set[Any] = set()
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(key_node, yaml.ScalarNode):
                        continue
                    key = self.construct_object(key_node)
                    try:
                        duplicate = key in seen
                        seen.add(key)
                    except TypeError:
                        continue
                    if duplicate:
                        raise _Limit(f"duplicate key {brief(key, 40)}", key_node.start_mark)
            return super().construct_mapping(node, deep=deep)

    return BoundedLoader


_LOADER: type | None = None


def load_yaml(text: str, where: str = "YAML text") -> Any:
    """yaml.safe_load within the bounds above; FileError "<where>: invalid YAML at line L: ..."."""
    global _LOADER
    yaml = _yaml()
    if _LOADER is None:
        _LOADER = _loader_class()
    loader = None
    try:
        loader = _LOADER(text)  # the reader refuses a control character here, before any parsing
        data = loader.get_single_data()
    except _Limit as exc:
        at = f" at line {exc.line}" if exc.line is not None else ""
        raise FileError(f"{where}: YAML{at}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "parse error"
        if isinstance(exc, yaml.reader.ReaderError):  # a control character: no mark, its offset instead
            at, problem = f" at character {exc.position}", f"unacceptable character #x{exc.character:04x}"
        raise FileError(f"{where}: invalid YAML{at}: {_clip(problem)}") from None
    except (ValueError, RecursionError, OverflowError) as exc:  # e.g. an integer beyond the digit limit
        raise FileError(f"{where}: invalid YAML: {_clip(str(exc))}") from None
    finally:
        if loader is not None:
            loader.dispose()
    return check_numbers(data, where)
