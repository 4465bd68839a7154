"""The compressed-image checks: what they refuse among legitimate images, and what
they cost a frame against the decode.

    python benchmarks/image_checks.py [--roots DIR ...] [--repeat 300]

Corpus: every image tests/support/images.py makes (OpenCV-written PNG/JPEG/WebP in many flavours at
sizes from 1x1 to 1600x900, hand-built palette/interlaced/low-bit PNGs) and every PNG, JPEG
and WebP file under --roots (default: ../shared/data, /usr/share, this Python's
site-packages). An image counts as legitimate when OpenCV decodes it to the size in its
header; each legitimate one must pass `check_compressed` and `decode_compressed` must give
OpenCV's own pixels (BGR decode, flipped). Prints, per source and format, the images, the
legitimate ones, those refused (listed with the reason) and pixel mismatches.

Cost: on a KITTI frame (1242x375 PNG) and a nuScenes CAM_FRONT frame (1600x900 JPEG) from
../shared/data, the median over --repeat runs of `check_compressed` (from bytes, and from a
memoryview as the ROS 2 decoder hands it), `compressed_size`, `cv2.imdecode` and the whole
`decode_compressed`.

At the cap (MAX_COMPRESSED_PIXELS, 4096x4096): ms and resident peak growth of
decode_compressed on the costliest legitimate images of that size (1-bit and 16-bit RGBA
PNG, sequential and progressive 4:4:4 JPEG, lossless and animated WebP), and on the lies the
checks refuse, against cv2.imdecode on the same bytes: a progressive JPEG with its last scan
repeated 250 times, an arithmetic-coded JPEG declaring 4096x4096, an animated 16-bit PNG.

The reproducer of a PNG bomb (a 51-byte PNG inside a sensor_msgs/CompressedImage): wall time and
resident peak growth (VmHWM, reset first) of the ROS 2 decoder on it, and of cv2.imdecode on
its PNG bytes alone (what the decoder did before the checks: ~2 GB, seconds).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import struct
import sys
import sysconfig
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from realdata import DATA  # noqa: E402

from mcaptools.errors import DecodeError  # noqa: E402
from mcaptools.io import ros2msg  # noqa: E402
from mcaptools.io.decode import decoder_for  # noqa: E402
from mcaptools.io.decode.compressed import (  # noqa: E402
    check_compressed,
    compressed_size,
    decode_compressed,
)
from mcaptools.io.encode import ros2 as encode_ros2  # noqa: E402
from tests.support import images  # noqa: E402
from tests.test_image_checks import REPRODUCER  # noqa: E402

OPENCV_BGR = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
KITTI_FRAME = DATA / "kitti-raw-2011_09_26" / "image_02" / "data" / "0000000000.png"
NUSCENES_GLOB = "*CAM_FRONT__*.jpg"


def _format(data: bytes) -> str:
    if data.startswith(images.PNG_SIGNATURE):
        return "PNG"
    if data.startswith(b"\xff\xd8"):
        return "JPEG"
    if data.startswith(b"RIFF"):
        return "WebP"
    return "other"


def _corpus(roots: list[Path]) -> Iterator[tuple[str, str, bytes]]:
    """(source, name, bytes) of every image to look at."""
    for s in images.opencv_samples():
        yield "written by OpenCV", s.name, s.data
    for s in images.flat_samples(images.SIZES):
        yield "written by OpenCV", s.name, s.data
    for s, _ in images.hand_built_samples():
        yield "built by hand", s.name, s.data
    for root in roots:
        for path in images.files_under([root]):
            yield f"files under {root}", str(path), path.read_bytes()


def check_corpus(roots: list[Path]) -> int:
    """Prints the table; the number of legitimate images refused or decoded differently."""
    counts: dict[tuple[str, str], Counter[str]] = {}
    failures: list[str] = []
    for source, name, data in _corpus(roots):
        c = counts.setdefault((source, _format(data)), Counter())
        c["images"] += 1
        try:
            width, height = compressed_size(data, "image")
        except DecodeError:
            continue  # not an image this reader takes (format, size): not the checks' doing
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), OPENCV_BGR) if data else None
        if bgr is None or bgr.shape[:2] != (height, width):
            continue
        c["legitimate"] += 1
        try:
            rgb = decode_compressed(data, "image")
        except DecodeError as err:
            c["refused"] += 1
            failures.append(f"refused: {name}: {err}")
            continue
        if not np.array_equal(rgb, bgr[:, :, ::-1]):
            c["other pixels"] += 1
            failures.append(f"other pixels: {name}")
    print("| source | format | images | legitimate (OpenCV decodes them) | refused | "
          "other pixels |\n|---|---|---:|---:|---:|---:|")  # fmt: skip
    for (source, fmt), c in sorted(counts.items()):
        print(f"| {source} | {fmt} | {c['images']} | {c['legitimate']} | {c['refused']} | "
              f"{c['other pixels']} |")  # fmt: skip
    for line in failures:
        print(f"- {line}")
    return len(failures)


def _median_us(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def _frame_row(path: Path, repeat: int) -> str:
    data = path.read_bytes()
    view = memoryview(b"\0" * 40 + data)[40:]  # as a CDR message's byte sequence
    buf = np.frombuffer(data, np.uint8)
    slow = max(repeat // 10, 5)
    check = _median_us(lambda: check_compressed(data), repeat)
    check_view = _median_us(lambda: check_compressed(view), repeat)
    size = _median_us(lambda: compressed_size(data, "x"), repeat)
    imdecode = _median_us(lambda: cv2.imdecode(buf, OPENCV_BGR), slow)
    decode = _median_us(lambda: decode_compressed(data, "x"), slow)
    w, h = compressed_size(data, "x")
    return (f"| {path.name} {w}x{h} {_format(data)} | {len(data)} | {check:.1f} / "
            f"{check_view:.1f} | {size:.1f} | {imdecode / 1000:.2f} | {decode / 1000:.2f} | "
            f"{100 * check / decode:.2f}% |")  # fmt: skip


def measure_cost(repeat: int) -> None:
    frames = [KITTI_FRAME, *sorted((DATA / "nuscenes-demo").glob(NUSCENES_GLOB))[:1]]
    print("\n| frame | bytes | check_compressed µs (bytes / memoryview) | compressed_size µs | "
          "cv2.imdecode ms | decode_compressed ms | checks / decode |\n"
          "|---|---:|---:|---:|---:|---:|---:|")  # fmt: skip
    for path in frames:
        if path.is_file():
            print(_frame_row(path, repeat))
        else:
            print(f"| {path.name}: absent (../shared/data) | | | | | | |")


def _peak_kb() -> int:
    status = Path("/proc/self/status").read_text()
    return next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM"))


def _cost(fn: Callable[[], object]) -> tuple[float, float, str]:
    """(ms, resident peak growth MB, outcome) of one call of `fn`."""
    Path("/proc/self/clear_refs").write_text("5")
    rss_kb = next(
        int(line.split()[1])
        for line in Path("/proc/self/status").read_text().splitlines()
        if line.startswith("VmRSS")
    )
    start = time.perf_counter()
    try:
        outcome = f"returned {type(fn()).__name__}"
    except DecodeError as err:
        outcome = f"DecodeError: {str(err).split(': ', 2)[-1]}"
    ms = 1000 * (time.perf_counter() - start)
    return ms, (_peak_kb() - rss_kb) / 1024, outcome


def measure_reproducer() -> None:
    name = ros2msg.COMPRESSED_IMAGE
    decoder = decoder_for("cdr", name, "ros2msg", ros2msg.full_definition(name).encode())
    assert decoder is not None
    message = encode_ros2.compressed_image(0, "camera", "png", REPRODUCER)
    buf = np.frombuffer(REPRODUCER, np.uint8)
    print("\n| the 51-byte PNG | ms | resident peak +MB | outcome |\n|---|---:|---:|---|")
    for what, fn in (
        (f"{name} decoder (with the checks)", lambda: decoder.decode(message, "/cam", 0)),
        ("cv2.imdecode on the PNG bytes (no checks)", lambda: cv2.imdecode(buf, OPENCV_BGR)),
    ):
        ms, mb, outcome = _cost(fn)
        print(f"| {what} | {ms:.2f} | {mb:.1f} | {outcome} |")


def _at_the_cap() -> Iterator[tuple[str, bytes]]:
    side = 4096
    flat, flat4 = np.zeros((side, side, 3), np.uint8), np.zeros((side, side, 4), np.uint16)
    photo = cv2.resize(np.random.default_rng(0).integers(0, 256, (64, 64, 3), np.uint8),
                       (side, side))  # fmt: skip
    s444 = (cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444)
    yield "PNG 1-bit grey, flat", images.png(np.zeros((side, side, 1), np.uint8), 1, 0)
    yield "PNG 16-bit RGBA, flat", images.encoded(flat4, ".png", (cv2.IMWRITE_PNG_COMPRESSION, 9))
    yield "JPEG sequential 4:4:4", images.encoded(photo, ".jpg", s444)
    progressive = images.encoded(photo, ".jpg", (*s444, cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    yield "JPEG progressive 4:4:4 (10 scans)", progressive
    yield "WebP lossless, flat", images.encoded(flat, ".webp", (cv2.IMWRITE_WEBP_QUALITY, 101))
    anim = cv2.Animation()
    anim.frames = [np.full((side, side, 3), 40 * i, np.uint8) for i in range(3)]
    anim.durations = [10, 10, 10]
    ok, buf = cv2.imencodeanimation(".webp", anim)
    assert ok
    yield "WebP animated, 3 frames", buf.tobytes()
    s420 = (cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420)
    p420 = images.encoded(photo, ".jpg", (*s420, cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    last = p420.rindex(b"\xff\xda")
    flood = p420[:-2] + p420[last:-2] * 11 + p420[-2:]
    yield "JPEG progressive 4:2:0, last scan x11 (21 scans: the most that passes)", flood
    black = images.encoded(flat, ".jpg", (*s444, cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    last = black.rindex(b"\xff\xda")
    yield "lie: progressive JPEG, last scan x250", black[:-2] + black[last:-2] * 250 + black[-2:]
    small = images.encoded(photo[:64, :64], ".jpg", (cv2.IMWRITE_JPEG_RST_INTERVAL, 1))
    sof = small.index(b"\xff\xc0")
    lie = bytearray(small)
    lie[sof + 1], lie[sof + 5 : sof + 9] = 0xC9, struct.pack(">HH", side, side)
    yield "lie: arithmetic JPEG declaring 4096x4096", bytes(lie)
    rows = zlib.compress(bytes((1 + 8 * side) * side), 9)
    actl = images.chunk(b"acTL", struct.pack(">II", 2, 0)) + images.chunk(
        b"fcTL", struct.pack(">IIIIIHHBB", 0, side, side, 0, 0, 1, 10, 0, 0)
    )
    yield "lie: animated 16-bit RGBA PNG", (
        images.PNG_SIGNATURE + images.ihdr(side, side, 16, 6) + actl
        + images.chunk(b"IDAT", rows) + images.chunk(b"IEND", b"")
    )  # fmt: skip


def measure_cap() -> None:
    print("\n| at the cap (4096x4096) | bytes | decode_compressed ms | +MB | outcome | "
          "cv2.imdecode ms | +MB |\n|---|---:|---:|---:|---|---:|---:|")  # fmt: skip
    for what, data in _at_the_cap():
        buf = np.frombuffer(data, np.uint8)
        ms, mb, outcome = _cost(lambda d=data: decode_compressed(d, "x"))  # type: ignore[misc]
        raw_ms, raw_mb, _ = _cost(lambda b=buf: cv2.imdecode(b, OPENCV_BGR))  # type: ignore[misc]
        print(f"| {what} | {len(data)} | {ms:.0f} | {mb:.0f} | {outcome[:70]} | {raw_ms:.0f} | "
              f"{raw_mb:.0f} |")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    site = Path(sysconfig.get_paths()["purelib"])
    parser.add_argument("--roots", type=Path, nargs="*", default=[DATA, Path("/usr/share"), site])
    parser.add_argument("--repeat", type=int, default=300)
    args = parser.parse_args()
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"OpenCV {cv2.__version__}\n")  # fmt: skip
    failures = check_corpus(args.roots)
    measure_cost(args.repeat)
    measure_cap()
    measure_reproducer()
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
