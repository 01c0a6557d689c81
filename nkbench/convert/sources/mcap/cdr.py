"""Vectorised ROS 2 CDR decoding of many messages at once (the fast path).

The generic ``mcap_ros2`` decoder builds a Python object per message, which caps a converter
at tens of thousands of messages per second. Pose messages have a simple layout, so the
fast path walks the layout once per *batch*: every message of a channel in one MCAP chunk is
described by its byte offset into the decompressed chunk, and each field read is one numpy
gather over all of them. Variable parts (strings, sequences) only move the per-message
cursor, so messages with different frame ids still decode together.

Layout rules follow XCDR1 as ROS 2 (Fast-DDS, Cyclone) writes it and as ``mcap_ros2`` reads it:
a 4-byte encapsulation header (byte 1: 0 big endian, 1 little endian), then fields in order,
each primitive aligned to its own size (at most 8) relative to the end of the header; strings
are a uint32 length (including the NUL) and bytes; sequences a uint32 count then elements.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

PRIMITIVE_SIZES = {
    "bool": 1,
    "byte": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float32": 4,
    "int64": 8,
    "uint64": 8,
    "float64": 8,
}
_NUMPY = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "float32": "f4",
    "int64": "i8",
    "uint64": "u8",
    "float64": "f8",
}
_BUILTIN_TYPES = {
    "builtin_interfaces/msg/Time": [("int32", "sec", None), ("uint32", "nanosec", None)],
    "builtin_interfaces/msg/Duration": [("int32", "sec", None), ("uint32", "nanosec", None)],
}


class CdrLayoutError(ValueError):
    """A schema the fast path cannot lay out, or a message that does not match its layout."""


@dataclass(frozen=True)
class Field:
    """One field of a message definition.

    ``array`` is None for a scalar, an int for a fixed array, -1 for a sequence.
    """

    type: str
    name: str
    array: int | None


def _normalize(type_name: str, package: str) -> str:
    if type_name in PRIMITIVE_SIZES or type_name in ("string", "wstring"):
        return type_name
    if type_name == "Header":
        return "std_msgs/msg/Header"
    if type_name in ("time", "duration"):  # ROS 1 spellings occasionally kept
        return "builtin_interfaces/msg/" + type_name.capitalize()
    parts = type_name.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return type_name


_FIELD_RE = re.compile(r"^([A-Za-z0-9_/]+)(<=\d+)?(\[(<=)?(\d*)\])?\s+([A-Za-z0-9_]+)(\s.*)?$")


def parse_ros2msg(schema_name: str, text: str) -> dict[str, list[Field]]:
    """Parse a ``ros2msg`` schema (a message and its dependencies) into field lists.

    Args:
        schema_name: The schema's name, e.g. ``geometry_msgs/msg/PoseStamped``.
        text: The concatenated definition text as MCAP stores it (``===`` separators and
            ``MSG: pkg/Type`` lines before each dependency).

    Returns:
        ``{full type name: [Field, ...]}`` including builtin time types.
    """
    types: dict[str, list[Field]] = {
        k: [Field(t, n, a) for t, n, a in v] for k, v in _BUILTIN_TYPES.items()
    }
    current = _normalize(schema_name, schema_name.split("/")[0])
    for section in re.split(r"^={3,}\s*$", text, flags=re.MULTILINE):
        lines = section.strip().splitlines()
        name = current
        fields: list[Field] = []
        for raw in lines:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            m = re.match(r"^MSG:\s+(\S+)$", line)
            if m:
                name = _normalize(m.group(1), m.group(1).split("/")[0])
                continue
            if re.match(r"^\S+\s+\w+\s*=", line):
                continue  # a constant: TYPE NAME=value
            fm = _FIELD_RE.match(line)
            if fm is None:
                raise CdrLayoutError(f"cannot parse field line {raw.strip()!r} of {name}")
            base, _bound, arr, _upper, size, fname, _default = fm.groups()
            if base.startswith("string") or base.startswith("wstring"):
                base = base.split("<", 1)[0]
            array: int | None = None
            if arr is not None:
                array = int(size) if size and not _upper else -1
            fields.append(Field(_normalize(base, name.split("/")[0]), fname, array))
        if fields or lines:
            types[name] = fields
        current = name
    return types


@dataclass
class CdrBatch:
    """Byte offsets of many CDR payloads inside one buffer.

    Attributes:
        buf: The buffer (uint8).
        start: Offset of each payload's first byte (the encapsulation header).
        end: Offset one past each payload's last byte.
    """

    buf: NDArray[np.uint8]
    start: NDArray[np.int64]
    end: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.start)


class CdrWalker:
    """Decode chosen fields of many messages of one type with vectorised gathers.

    Args:
        types: Output of :func:`parse_ros2msg`.
        root: The message type to decode.
        wanted: Field paths to extract, dotted (``pose.position.x``); a ``[]`` after a
            sequence name (``transforms[].child_frame_id``) extracts from every element, giving
            keys ``transforms[0].child_frame_id``, ``transforms[1]...``. A string leaf yields
            ``(offset, length)`` arrays under ``path`` and ``path + "#len"``.
    """

    def __init__(self, types: dict[str, list[Field]], root: str, wanted: list[str]) -> None:
        if root not in types:
            raise CdrLayoutError(f"schema has no definition for {root}")
        self.types = types
        self.root = root
        self.wanted = wanted
        self._prefixes = set()
        for w in wanted:
            parts = w.split(".")
            for i in range(1, len(parts) + 1):
                self._prefixes.add(".".join(parts[:i]))
        self._check(root, set())

    def _check(self, t: str, seen: set[str]) -> None:
        if t in PRIMITIVE_SIZES or t == "string":
            return
        if t == "wstring":
            raise CdrLayoutError("wstring fields are not supported by the fast path")
        if t not in self.types:
            raise CdrLayoutError(f"schema has no definition for {t}")
        if t in seen:
            raise CdrLayoutError(f"recursive type {t}")
        for f in self.types[t]:
            self._check(f.type, seen | {t})

    def decode(self, batch: CdrBatch) -> dict[str, np.ndarray]:
        """Decode the wanted fields of every message in ``batch``."""
        n = len(batch)
        out: dict[str, np.ndarray] = {}
        if n == 0:
            return out
        buf = batch.buf
        if np.any(batch.end - batch.start < 4):
            raise CdrLayoutError("CDR payload shorter than its 4-byte header")
        kind = buf[batch.start + 1]
        if np.any(kind > 1):
            raise CdrLayoutError("parameter-list CDR (PL_CDR) is not supported by the fast path")
        for little in (True, False):
            sel = np.nonzero((kind == 1) == little)[0]
            if len(sel) == 0:
                continue
            part: dict[str, np.ndarray] = {}
            state = _WalkState(buf, batch.start[sel] + 4, batch.end[sel], little)
            idx = np.arange(len(sel))
            self._walk(self.root, "", state, idx, part)
            if len(sel) == n:
                return part
            for k, v in part.items():
                if k not in out:
                    out[k] = np.zeros((n, *v.shape[1:]), dtype=v.dtype)
                    if v.dtype.kind == "f":
                        out[k][:] = np.nan
                out[k][sel] = v
        return out

    def _wants(self, path: str) -> bool:
        return path in self._prefixes

    def _walk(self, t: str, prefix: str, st: _WalkState, idx: np.ndarray, out: dict) -> None:
        fields = self.types[t]
        if not fields:
            st.skip(idx, 1, 1)  # ROS 2 gives empty messages one uint8 member
            return
        for f in fields:
            path = f"{prefix}{f.name}"
            want = self._wants(path) or (f.array is not None and self._wants(path + "[]"))
            if f.array is None:
                self._one(f.type, path, want, st, idx, out)
            elif f.array >= 0:
                if f.type in PRIMITIVE_SIZES:
                    self._prim_array(f.type, f.array, path, want, st, idx, out)
                else:
                    for i in range(f.array):
                        self._one(f.type, f"{path}[{i}]", want, st, idx, out, base=path + "[]")
            else:
                count = st.read(idx, "uint32")
                if f.type in PRIMITIVE_SIZES and f.type in (
                    "uint8",
                    "int8",
                    "byte",
                    "char",
                    "bool",
                ):
                    if want:
                        st.store(out, path + "#count", idx, count)
                    st.advance(idx, count.astype(np.int64))
                    continue
                if want:
                    st.store(out, path + "#count", idx, count)
                top = int(count.max()) if len(count) else 0
                for i in range(top):
                    sub = idx[count > i]
                    if f.type in PRIMITIVE_SIZES:
                        st.read(sub, f.type)  # element-wise alignment, as the reference decoder
                    else:
                        self._one(f.type, f"{path}[{i}]", want, st, sub, out, base=path + "[]")

    def _one(self, t, path, want, st, idx, out, base: str | None = None) -> None:
        key_want = want or (base is not None and self._wants(base))
        if t in PRIMITIVE_SIZES:
            v = st.read(idx, t)
            if key_want:
                st.store(out, path, idx, v)
        elif t == "string":
            off, ln = st.string(idx)
            if key_want:
                st.store(out, path, idx, off)
                st.store(out, path + "#len", idx, ln)
        else:
            if base is not None and self._wants(base):
                # Expand a "[]" request into this element's concrete prefix.
                self._expand(base, path)
            self._walk(t, path + ".", st, idx, out)

    def _expand(self, base: str, concrete: str) -> None:
        for w in self.wanted:
            if w.startswith(base + "."):
                rest = w[len(base) :]
                parts = (concrete + rest).split(".")
                for i in range(1, len(parts) + 1):
                    self._prefixes.add(".".join(parts[:i]))

    def _prim_array(self, t, n, path, want, st, idx, out) -> None:
        size = PRIMITIVE_SIZES[t]
        if want:
            vals = np.stack([st.read(idx, t) for _ in range(n)], axis=-1)
            st.store(out, path, idx, vals)
        else:
            st.align(idx, size)
            st.advance(idx, np.full(len(idx), n * size, dtype=np.int64))


class _WalkState:
    """Per-message cursors over a shared buffer."""

    def __init__(self, buf, origin, end, little: bool) -> None:
        self.buf = buf
        self.origin = origin  # offset of byte 0 after the encapsulation header
        self.end = end
        self.pos = np.zeros(len(origin), dtype=np.int64)  # relative to origin
        self.bo = "<" if little else ">"
        self.n = len(origin)

    def align(self, idx, size: int) -> None:
        if size > 1:
            p = self.pos[idx]
            self.pos[idx] = (p + size - 1) // size * size

    def advance(self, idx, nbytes) -> None:
        self.pos[idx] += nbytes
        if len(idx) and np.any(self.origin[idx] + self.pos[idx] > self.end[idx]):
            raise CdrLayoutError("message shorter than its schema's layout")

    def skip(self, idx, size: int, count: int) -> None:
        self.align(idx, size)
        self.advance(idx, np.full(len(idx), size * count, dtype=np.int64))

    def read(self, idx, t: str) -> np.ndarray:
        size = PRIMITIVE_SIZES[t]
        self.align(idx, size)
        at = self.origin[idx] + self.pos[idx]
        if len(idx) and np.any(at + size > self.end[idx]):
            raise CdrLayoutError("message shorter than its schema's layout")
        raw = self.buf[at[:, None] + np.arange(size)]
        vals = raw.view(np.dtype(self.bo + _NUMPY[t])).reshape(len(idx))
        self.pos[idx] += size
        return vals.astype(np.dtype(_NUMPY[t]), copy=False)

    def string(self, idx) -> tuple[np.ndarray, np.ndarray]:
        ln = self.read(idx, "uint32").astype(np.int64)
        off = self.origin[idx] + self.pos[idx]
        self.advance(idx, ln)
        # Strings count their NUL; serialisers differ on empty strings (length 0 or 1).
        return off, np.maximum(ln - 1, 0)

    def store(self, out: dict, key: str, idx, values: np.ndarray) -> None:
        arr = out.get(key)
        if arr is None:
            shape = (self.n, *values.shape[1:])
            if values.dtype.kind == "f":
                arr = np.full(shape, np.nan, dtype=values.dtype)
            else:
                arr = np.zeros(shape, dtype=values.dtype)
            out[key] = arr
        arr[idx] = values


def strings_equal(
    buf: NDArray[np.uint8], off: np.ndarray, ln: np.ndarray, value: str
) -> NDArray[np.bool_]:
    """Which of the strings at (off, ln) in ``buf`` equal ``value`` (vectorised)."""
    target = np.frombuffer(value.encode(), dtype=np.uint8)
    ok = ln == len(target)
    if not np.any(ok) or len(target) == 0:
        return ok
    sel = np.nonzero(ok)[0]
    got = buf[off[sel][:, None] + np.arange(len(target))]
    ok[sel] = np.all(got == target[None, :], axis=1)
    return ok


def string_values(buf: NDArray[np.uint8], off: np.ndarray, ln: np.ndarray) -> list[str]:
    """The distinct strings at (off, ln), for messages and summaries."""
    seen: dict[tuple[int, int], str] = {}
    for o, n in zip(off.tolist(), ln.tolist(), strict=True):
        if (o, n) not in seen:
            seen[(o, n)] = bytes(buf[o : o + n]).decode("utf-8", "replace")
    return sorted(set(seen.values()))
