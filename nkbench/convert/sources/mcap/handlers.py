"""Per-channel handlers of an MCAP scan: each collects one topic's messages into compact
arrays (poses through the vectorised CDR walker where the layout allows, else the generic
decoders; feature arrays, strings, image references), and the message decoders they use.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nkbench.convert.paths import sanitize_component
from nkbench.convert.sources.mcap.cdr import CdrBatch, CdrLayoutError, CdrWalker, parse_ros2msg
from nkbench.convert.sources.mcap.poses import (
    FAST_KINDS,
    PoseKind,
    attr,
    fast_extract,
    generic_extract,
)
from nkbench.errors import ConvertError

FEATURE_SCHEMAS = ("std_msgs/msg/Float32MultiArray", "std_msgs/Float32MultiArray")
STRING_SCHEMAS = ("std_msgs/msg/String", "std_msgs/String")
IMAGE_SCHEMAS = (
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/CompressedImage",
    "foxglove.CompressedImage",
)
SUPPORTED_ENCODINGS = ("cdr", "json", "protobuf")
_VELOCITY_KINDS = ("odometry", "px4_odometry", "px4_local_position")


def _decoder_for(path: Path, channel, schema):
    """A bytes -> object decoder for a channel, or a ConvertError naming the problem."""
    enc = channel.message_encoding
    if enc == "json":
        return json.loads
    if schema is None:
        raise ConvertError(f"{path}: topic {channel.topic} has no schema; cannot decode {enc}")
    if enc == "cdr":
        if schema.encoding == "ros2idl":
            raise ConvertError(
                f"{path}: topic {channel.topic} uses a ros2idl schema ({schema.name}); only "
                "ros2msg schemas can be decoded (record with ros2msg definitions)"
            )
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        dec = Ros2Factory().decoder_for(enc, schema)
    elif enc == "protobuf":
        from mcap_protobuf.decoder import DecoderFactory as PbFactory

        dec = PbFactory().decoder_for(enc, schema)
    else:
        raise ConvertError(
            f"{path}: topic {channel.topic} has message encoding {enc!r}; supported: "
            + ", ".join(SUPPORTED_ENCODINGS)
        )
    if dec is None:
        raise ConvertError(
            f"{path}: topic {channel.topic}: cannot decode {enc} with schema encoding "
            f"{schema.encoding!r}"
        )
    return dec


class Handler:
    """Accumulates what one channel contributes."""

    def __init__(self, path: Path, channel, schema) -> None:
        self.path = path
        self.channel = channel
        self.schema = schema
        self._decoder = None

    def decoder(self):
        if self._decoder is None:
            self._decoder = _decoder_for(self.path, self.channel, self.schema)
        return self._decoder

    def feed(self, data: bytes, buf: np.ndarray, starts, ends, log_ns) -> None:
        raise NotImplementedError

    def decode_each(self, data: bytes, starts, ends):
        dec = self.decoder()
        for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
            try:
                yield dec(data[s:e])
            except Exception as err:  # the decoders raise many types on bad payloads
                raise ConvertError(
                    f"{self.path}: topic {self.channel.topic}: undecodable message ({err})"
                ) from None


class _Columns:
    """Append-only numpy columns: preallocated to the expected count, doubled when full.

    Keeps one copy of the extracted values (no list of batches to concatenate at the end),
    so peak memory is the output plus one chunk.
    """

    def __init__(self, width: int, expected: int = 0) -> None:
        cap = max(int(expected), 1024)
        self.log = np.empty(cap, np.int64)
        self.stamp = np.empty(cap, np.int64)
        self.vals = np.empty((cap, width), np.float64)
        self.n = 0

    def append(self, log_ns, stamp_ns, vals) -> None:
        k = len(log_ns)
        if self.n + k > len(self.log):
            cap = max(2 * len(self.log), self.n + k)
            for name in ("log", "stamp", "vals"):
                old = getattr(self, name)
                new = np.empty((cap, *old.shape[1:]), old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        sl = slice(self.n, self.n + k)
        self.log[sl] = log_ns
        self.stamp[sl] = stamp_ns
        self.vals[sl] = vals[:, : self.vals.shape[1]]
        self.n += k

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n
        if n < 0.75 * len(self.log):  # trim a large over-allocation
            return self.log[:n].copy(), self.stamp[:n].copy(), self.vals[:n].copy()
        return self.log[:n], self.stamp[:n], self.vals[:n]


class PoseHandler(Handler):
    """Poses of one pose-bearing channel, via the fast path when it applies."""

    def __init__(
        self,
        path,
        channel,
        schema,
        kind: PoseKind,
        child: str | None,
        fast: bool,
        expected: int = 0,
    ):
        super().__init__(path, channel, schema)
        self.kind = kind
        self.child = child
        # Columns: x y z qw qx qy qz (+ vx vy vz for kinds that carry a velocity).
        width = 10 if kind.name in _VELOCITY_KINDS else 7
        self.columns = _Columns(width, expected)
        self.children: set[str] = set()
        self.walker: CdrWalker | None = None
        self.fast_used = 0
        self.generic_used = 0
        if (
            fast
            and kind.name in FAST_KINDS
            and channel.message_encoding == "cdr"
            and schema is not None
            and schema.encoding == "ros2msg"
        ):
            try:
                types = parse_ros2msg(schema.name, schema.data.decode())
                self.walker = CdrWalker(types, _norm(schema.name), list(kind.fast_fields))
            except (CdrLayoutError, UnicodeDecodeError):
                self.walker = None  # unusual schema text: the generic decoder handles it

    def feed(self, data, buf, starts, ends, log_ns) -> None:
        if self.walker is not None:
            try:
                fields = self.walker.decode(CdrBatch(buf, starts, ends))
                batch = fast_extract(self.kind, fields, buf, log_ns, self.child)
                if batch.child_frames:
                    self.children |= batch.child_frames
                self.columns.append(batch.log_ns, batch.stamp_ns, batch.values)
                self.fast_used += len(log_ns)
                return
            except (CdrLayoutError, KeyError):
                pass  # a layout surprise in this batch: decode it the generic way
        stamps, vals, keep = [], [], []
        for i, obj in enumerate(self.decode_each(data, starts, ends)):
            r = generic_extract(self.kind, obj, self.child, self.children)
            if r is not None:
                stamps.append(r[0])
                vals.append(r[1])
                keep.append(i)
        self.generic_used += len(log_ns)
        if keep:
            self.columns.append(
                np.asarray(log_ns)[keep],
                np.asarray(stamps, dtype=np.int64),
                np.asarray(vals, dtype=np.float64).reshape(-1, 10),
            )

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.columns.arrays()


class FeatureHandler(Handler):
    """Float32MultiArray view features: (V, D) from the layout, one vector per message."""

    def __init__(self, path, channel, schema):
        super().__init__(path, channel, schema)
        self.times: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.shape: tuple[int, int] | None = None
        self.labels: list[str] = []

    def feed(self, data, buf, starts, ends, log_ns) -> None:
        rows = []
        for obj in self.decode_each(data, starts, ends):
            vec = np.asarray(attr(obj, "data") or [], dtype=np.float32)
            if self.shape is None:
                dims = attr(obj, "layout.dim") or []
                sizes = [int(attr(d, "size")) for d in dims]
                self.labels = [str(attr(d, "label") or "") for d in dims]
                self.shape = (sizes[0], sizes[1]) if len(sizes) >= 2 else (1, len(vec))
            if vec.size != self.shape[0] * self.shape[1]:
                raise ConvertError(
                    f"{self.path}: topic {self.channel.topic}: a feature message has "
                    f"{vec.size} values, the layout says {self.shape[0]}x{self.shape[1]}"
                )
            rows.append(vec)
        if rows:
            self.rows.append(np.stack(rows))
            self.times.append(np.asarray(log_ns, dtype=np.int64))


class TextHandler(Handler):
    """String messages (instruction text)."""

    def __init__(self, path, channel, schema):
        super().__init__(path, channel, schema)
        self.values: list[str] = []

    def feed(self, data, buf, starts, ends, log_ns) -> None:
        for obj in self.decode_each(data, starts, ends):
            self.values.append(str(attr(obj, "data") or ""))


class TimesHandler(Handler):
    """Only the log times of a channel (images as references, episode markers)."""

    def __init__(self, path, channel, schema):
        super().__init__(path, channel, schema)
        self.times: list[np.ndarray] = []

    def feed(self, data, buf, starts, ends, log_ns) -> None:
        self.times.append(np.asarray(log_ns, dtype=np.int64))

    def all(self) -> np.ndarray:
        return np.concatenate(self.times) if self.times else np.zeros(0, np.int64)


class ImageHandler(TimesHandler):
    """Compressed images: log times, and with a staging folder the image bytes as files.

    Bytes go to disk as they are read (``<staging>/<log time ns>.<ext>``), so images never
    accumulate in memory; the converter later copies the ones steps use into the dataset.
    """

    def __init__(self, path, channel, schema, staging: Path | None):
        super().__init__(path, channel, schema)
        self.staging = staging
        self.files: list[str] = []
        if staging is not None:
            staging.mkdir(parents=True, exist_ok=True)

    def feed(self, data, buf, starts, ends, log_ns) -> None:
        super().feed(data, buf, starts, ends, log_ns)
        if self.staging is None:
            return
        for t, obj in zip(
            np.asarray(log_ns).tolist(), self.decode_each(data, starts, ends), strict=True
        ):
            raw = attr(obj, "data")
            if isinstance(raw, str):  # JSON carries bytes as base64
                import base64

                raw = base64.b64decode(raw)
            elif raw is not None and not isinstance(raw, (bytes, bytearray)):
                raw = bytes(bytearray(raw))
            fmt = str(attr(obj, "format") or "").lower()
            ext = "jpg" if ("jpeg" in fmt or "jpg" in fmt) else ("png" if "png" in fmt else "bin")
            out = self.staging / f"{t}.{ext}"
            out.write_bytes(raw or b"")
            self.files.append(str(out))


def _norm(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def view_name_of(topic: str) -> str:
    """A view name from an image topic (``/uav/front/image/compressed`` -> ``front``)."""
    generic = {"image", "compressed", "image_raw", "image_rect", "camera", "color", "rgb", ""}
    parts = [p for p in topic.split("/") if p.lower() not in generic]
    # The name becomes a folder (--images files): never '..' or anything with a separator.
    return sanitize_component(parts[-1] if parts else topic.strip("/").replace("/", "_"))
