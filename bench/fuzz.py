"""Fuzz pass over the inputs: mutated release sessions, work folders and datasets.

Each case copies a small valid input, mutates it (bytes flipped, cut, inserted; values
replaced by hostile ones; files swapped for FIFOs, symlinks out, zero-padded duplicates;
JSON nested deep), runs the stage that reads it in-process, and classifies the outcome:

    ok          the stage ran
    refused     a one-line AndError (what a user sees as `error: <path>: <message>`)
    traceback   any other exception (a bug: the message is listed once per kind)
    hang        still running after --timeout s (SIGALRM)
    outside     a file outside the stage's output changed (size, mtime or inode; a
                sentinel folder beside the inputs is watched too)

    python bench/fuzz.py [--cases 10000 | --minutes 20] [--seed 0] [--timeout 10]

Families, run in turn: ``release`` (read_session + import_session of a 12-frame session),
``work`` (segment of an imported recording: build_dataset), ``dataset`` (AndDataset,
validate --deep, the loader on a few clips). Prints one table row per family.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from and_dataset.core.errors import AndError  # noqa: E402

INTERESTING_INTS = [0, -1, 1, 7, 2**31 - 1, 2**31, 2**62, 2**63 - 1, 2**63, 2**70, 600_000_000]
INTERESTING_FLOATS = [0.0, -0.0, 1e308, -1e308, 1e-308, float("nan"), float("inf"), -1.0]
INTERESTING_TEXT = ["", "..", "/etc/passwd", "../../x", "a\nerror: forged", "\u202e", "x" * 300]


class Hang(Exception):
    pass


LAST = [""]  # what the last mutation did, named in the hang and outside lines


@contextlib.contextmanager
def deadline(seconds: float):
    def ring(*_):
        raise Hang

    old = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def watch(root: Path, skip: Path) -> dict:
    """(size, mtime, inode, kind) of every path under ``root`` outside ``skip``."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = [
            d for d in dirnames if here / d != skip and not d.startswith(f".{skip.name}")
        ]
        for name in filenames + dirnames:
            if name.endswith(".lock"):
                continue
            st = (here / name).lstat()
            if os.path.isdir(here / name) and not os.path.islink(here / name):
                out[here / name] = (st.st_ino, st.st_mode)  # its entries are listed themselves
            else:
                out[here / name] = (st.st_size, st.st_mtime_ns, st.st_ino, st.st_mode)
    return out


# --- mutations -----------------------------------------------------------------------------


def mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(6)
    if not b or kind == 0:
        return bytes(b[: rng.randrange(len(b) + 1)])  # cut short
    pos = rng.randrange(len(b))
    if kind == 1:
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == 2:
        b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
    elif kind == 3:
        b[pos : pos + rng.randint(1, 32)] = bytes([rng.choice((0, 0xFF, 0x7F))]) * rng.randint(
            1, 32
        )
    elif kind == 4:
        n = rng.randint(1, 64)
        b[pos:pos] = b[pos : pos + n] * rng.randint(2, 50)
    else:
        b[pos : pos + 8] = rng.choice(INTERESTING_INTS).to_bytes(16, "little", signed=True)[:8]
    return bytes(b)


def hostile_value(rng: random.Random, depth: int = 0):
    kind = rng.randrange(9 if depth < 4 else 4)
    if kind == 0:
        return rng.choice(INTERESTING_INTS)
    if kind == 1:
        return rng.choice(INTERESTING_FLOATS)
    if kind == 2:
        return rng.choice(INTERESTING_TEXT)
    if kind == 3:
        return rng.choice([None, True, b"\0" * 3, np.int64(5), np.float32(1.5)])
    if kind == 4:
        return [hostile_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    if kind == 5:
        return tuple(hostile_value(rng, depth + 1) for _ in range(rng.randint(0, 4)))
    if kind == 6:
        return {str(hostile_value(rng, depth + 1)): hostile_value(rng, depth + 1)}
    if kind == 7:
        shape = tuple(rng.randint(0, 4) for _ in range(rng.randint(0, 3)))
        return np.zeros(shape, rng.choice(["i8", "f4", "u1", "b1"]))
    return np.array([[rng.choice(INTERESTING_INTS[:8]), 5]], np.int64)


def mutate_info(rng: random.Random, path: Path) -> None:
    """rgb_info.pkl: bytes, entries replaced by hostile values, or crafted bombs."""
    info = pickle.loads(path.read_bytes())
    kind = rng.randrange(4)
    if kind == 0:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    if kind == 1:
        i = rng.randrange(len(info))
        entry = list(info[i])
        entry[rng.randrange(2)] = hostile_value(rng)
        info[i] = tuple(entry)
    elif kind == 2:
        info = hostile_value(rng)
    else:
        levels = rng.randint(3, 14)
        ops = b"\x80\x04(K\x01l\x94"
        for i in range(levels):
            ops += b"(" + (b"h" + bytes([i])) * rng.randint(2, 12) + b"l\x94"
        path.write_bytes(ops + b".")
        return
    try:
        path.write_bytes(pickle.dumps(info, protocol=rng.choice([2, 4, 5])))
    except (pickle.PicklingError, TypeError, ValueError, OverflowError):
        path.write_bytes(b"\x80\x04N.")


def mutate_npy(rng: random.Random, path: Path) -> None:
    arr = np.load(path)
    kind = rng.randrange(4)
    if kind == 0:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
    elif kind == 1:
        flat = arr.astype(np.float64).ravel()
        flat[rng.randrange(flat.size)] = rng.choice(INTERESTING_FLOATS)
        np.save(path, flat.reshape(arr.shape))
    elif kind == 2:
        shape = tuple(rng.choice([0, 1, 3, 4, 10**6, 10**10]) for _ in range(rng.randint(1, 3)))
        with path.open("wb") as fh:
            np.lib.format.write_array_header_1_0(
                fh, {"descr": "<f8", "fortran_order": False, "shape": shape}
            )
            fh.write(b"\0" * 64)
    else:
        np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)


def mutate_text(rng: random.Random, path: Path) -> None:
    lines = path.read_text().splitlines()
    kind = rng.randrange(4)
    i = rng.randrange(1, len(lines)) if len(lines) > 1 else 0
    if kind == 0:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    if kind == 1:
        del lines[i]
    elif kind == 2:
        lines.insert(i, lines[rng.randrange(len(lines))])
    else:
        cells = lines[i].split(",")
        j = rng.randrange(len(cells))
        cells[j] = str(rng.choice(INTERESTING_INTS + INTERESTING_FLOATS + ["", "abc", "1,2"]))
        lines[i] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def swap_file(rng: random.Random, path: Path, outside: Path) -> None:
    """The file replaced by a FIFO, a symlink out of the input, a folder, or nothing."""
    path.unlink()
    kind = rng.randrange(4)
    LAST[0] = f"{path.name} -> {('FIFO', 'symlink out', 'folder', 'nothing')[kind]}"
    if kind == 0:
        os.mkfifo(path)
    elif kind == 1:
        path.symlink_to(outside)
    elif kind == 2:
        path.mkdir()


def mutate_release(rng: random.Random, session: Path, sentinel: Path) -> None:
    frames = session / "rgb_data/undistorted_aa"
    kind = rng.randrange(10)
    LAST[0] = f"release mutation {kind}"
    pngs = sorted(frames.glob("*_undistorted_*[0-9].png"))
    if kind <= 2:
        mutate_info(rng, session / "rgb_data/rgb_info.pkl")
    elif kind == 3:
        npys = [
            *sorted(session.glob("rgb_data/*.npy")),
            session / "xyz_world.npy",
            *sorted(frames.glob("*.npy")),
        ]
        mutate_npy(rng, rng.choice(npys))
    elif kind == 4:
        mutate_text(rng, session / "slam/closed_loop_trajectory.csv")
    elif kind == 5:
        p = rng.choice(pngs)
        p.write_bytes(mutate_bytes(rng, p.read_bytes()))
    elif kind == 6:
        p = rng.choice(pngs)
        data = bytearray(p.read_bytes())
        data[16:24] = rng.randint(0, 2**32 - 1).to_bytes(4, "big") + rng.randint(0, 70000).to_bytes(
            4, "big"
        )
        p.write_bytes(bytes(data))
    elif kind == 7:
        candidates = [
            *pngs,
            *sorted(frames.glob("*.npy")),
            *sorted(session.glob("rgb_data/*.*")),
            session / "xyz_world.npy",
        ]
        swap_file(rng, rng.choice(candidates), sentinel / "secret.bin")
    elif kind == 8:
        p = rng.choice(pngs)
        shutil.copy(p, p.with_name("0" * rng.randint(1, 3) + p.name))
    else:
        np.save(session / "rgb_data/pix_T_rgbcam_ver_aa.npy", np.array(
            [[rng.choice(INTERESTING_FLOATS + [16.0]), 0, rng.choice([15.5, -3.0, 1e308])],
             [0, 16.0, 15.5], [0, 0, 1]]))  # fmt: skip


def mutate_table(rng: random.Random, path: Path, columns: list[str]) -> None:
    """One value of one column of a Parquet table replaced by a hostile one, or the file's
    bytes mutated."""
    if rng.random() < 0.25:
        LAST[0] = f"{path.name} bytes"
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    t = pq.read_table(path)
    name = rng.choice([c for c in columns if c in t.column_names])
    field = t.schema.field(name)
    values = t[name].to_pylist()
    i = rng.randrange(len(values))
    if pa.types.is_string(field.type):
        values[i] = rng.choice(INTERESTING_TEXT + ["frames/../../../sentinel/secret.bin"])
    elif pa.types.is_integer(field.type):
        values[i] = rng.choice(INTERESTING_INTS)
    elif pa.types.is_floating(field.type):
        values[i] = rng.choice(INTERESTING_FLOATS)
    elif pa.types.is_fixed_size_list(field.type) or pa.types.is_list(field.type):
        inner = list(values[i])
        j = rng.randrange(len(inner))
        inner[j] = (
            rng.choice(INTERESTING_FLOATS)
            if isinstance(inner[j], float)
            else rng.choice(INTERESTING_INTS)
        )
        values[i] = inner
    elif pa.types.is_binary(field.type):
        values[i] = mutate_bytes(rng, values[i] or b"")
    elif pa.types.is_boolean(field.type):
        values[i] = not values[i]
    try:
        col = pa.array(values, field.type)
    except (pa.ArrowInvalid, OverflowError, TypeError):
        return
    LAST[0] = f"{path.name} {name}[{i}] = {values[i]!r:.40}"
    t = t.set_column(t.column_names.index(name), field, col)
    pq.write_table(t, path, row_group_size=rng.choice([None, 3, 8, 64]))


def mutate_json(rng: random.Random, path: Path) -> None:
    kind = rng.randrange(4)
    LAST[0] = f"{path.name} json mutation {kind}"
    if kind == 0:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    if kind == 1:
        path.write_text("[" * 200_000 + "]" * 200_000)
        return
    data = json.loads(path.read_text())

    def pick(node):
        while isinstance(node, dict | list) and node and rng.random() < 0.7:
            key = rng.choice(list(node)) if isinstance(node, dict) else rng.randrange(len(node))
            if not isinstance(node[key], dict | list) or not node[key]:
                return node, key
            node = node[key]
        return None

    found = pick(data)
    if found is not None:
        node, key = found
        if kind == 2 and isinstance(node, dict):
            del node[key]
        else:
            node[key] = hostile_value(rng)
    path.write_text(json.dumps(data, default=str))


# --- the stages ----------------------------------------------------------------------------


def run_release(case: Path, out: Path) -> None:
    from and_dataset.interop import release
    from and_dataset.interop.release_import import import_session

    for session in release.find_sessions(case / "release"):
        if hasattr(release, "check_session_path"):  # absent before: find_sessions checked
            release.check_session_path(case / "release", session)
        s = release.read_session(session)
        import_session(s, out, "Plaza", None, progress=False, threads=1)


def run_work(case: Path, out: Path) -> None:
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.ingest.ingested import find_recordings
    from and_dataset.shards.writer import SegmentConfig, build_dataset

    recordings, _ = find_recordings(case / "work")
    cfg = SegmentConfig(clip=ClipConfig(2, 2, 0.1, 0.1), row_group_frames=8)
    build_dataset(recordings, out, cfg, progress=False)


def run_dataset(case: Path, out: Path) -> None:
    from and_dataset.loader import ClipDataset, SampleConfig
    from and_dataset.shards.validate import validate_dataset

    validate_dataset(case / "ds", deep=True)
    clips = ClipDataset(case / "ds", config=SampleConfig(image_size=32, gaze=True),
                        allow_unblurred=True)  # fmt: skip
    for i in range(0, len(clips), max(1, len(clips) // 4)):
        clips[i]


def fix_checksums(ds: Path) -> None:
    from and_dataset.core.provenance import sha256_file

    try:
        entries = json.loads((ds / "meta/shards.json").read_text())
        for e in entries:
            p = ds / e["file"]
            e["bytes"], e["sha256"] = p.stat().st_size, sha256_file(p)
        (ds / "meta/shards.json").write_text(json.dumps(entries))
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        pass


def mutate_work(rng, case: Path, sentinel: Path) -> None:
    rec = min(p for p in (case / "work").iterdir() if p.is_dir())
    kind = rng.randrange(5)
    if kind <= 2:
        mutate_table(rng, rec / "frames.parquet", ["file", "depth_file", "frame_index", "t_ns",
                     "world_T_camera", "pose_valid", "gravity_world", "gaze_yaw"])  # fmt: skip
    elif kind == 3:
        mutate_json(rng, rec / rng.choice(["manifest.json", "camera.json"]))
    else:
        frames = sorted((rec / "frames").iterdir())
        p = rng.choice(frames)
        if rng.random() < 0.5:
            p.write_bytes(mutate_bytes(rng, p.read_bytes()))
        else:
            swap_file(rng, p, sentinel / "secret.bin")


def mutate_dataset(rng, case: Path, sentinel: Path) -> None:
    ds = case / "ds"
    kind = rng.randrange(5)
    if kind == 0:
        mutate_json(rng, ds / "meta" / rng.choice(["info.json", "shards.json", "recordings.json"]))
        return
    if kind <= 2:
        mutate_table(rng, min((ds / "shards").glob("*.clips.parquet")), ["frame_rows", "t_ns",
                     "frame_indices", "canon_T_camera", "recording_id"])  # fmt: skip
    else:
        mutate_table(rng, min((ds / "shards").glob("*.frames.parquet")), ["jpeg", "K", "width",
                     "height", "frame_index", "depth_png", "gaze_yaw", "camera_T_cpf"])  # fmt: skip
    if rng.random() < 0.7:
        fix_checksums(ds)  # so that validate and the loader get past the checksums


FAMILIES = {"release": (mutate_release, run_release), "work": (mutate_work, run_work),
            "dataset": (mutate_dataset, run_dataset)}  # fmt: skip


def make_bases(root: Path) -> None:
    """The valid inputs every case starts from."""
    from test_release_import import make_session

    from and_dataset.interop.release import read_session
    from and_dataset.interop.release_import import import_session
    from and_dataset.shards.writer import SegmentConfig, build_dataset

    make_session(root / "base/release")
    s = read_session(root / "base/release/Plaza_jan10")
    import_session(s, root / "base/work", "Plaza", "train", progress=False, threads=1)
    from and_dataset.clips.segment import ClipConfig

    cfg = SegmentConfig(clip=ClipConfig(2, 2, 0.1, 0.1), row_group_frames=8)
    build_dataset([root / "base/work/Plaza_jan10"], root / "base/ds", cfg, progress=False)


def one_case(root: Path, family: str, rng: random.Random, timeout: float, stats, kinds) -> None:
    mutate, stage = FAMILIES[family]
    case = root / "case"
    if case.exists():
        subprocess.run(["chmod", "-R", "u+rwX", str(case)], check=False)
        shutil.rmtree(case)
    part = {"release": "release", "work": "work", "dataset": "ds"}[family]
    shutil.copytree(root / "base" / part, case / part, symlinks=True)
    sentinel = root / "sentinel"
    try:
        mutate(rng, case / "release/Plaza_jan10" if family == "release" else case, sentinel)
    except (OSError, ValueError, IndexError, KeyError, TypeError, pa.ArrowException) as exc:
        stats["skipped"] += 1  # the mutation itself did not apply
        if os.environ.get("FUZZ_DEBUG"):
            print("mutation failed:", family, type(exc).__name__, exc)
        return
    out = case / "out"
    before = watch(root, out)
    try:
        with deadline(timeout):
            stage(case, out)
        stats["ok"] += 1
    except AndError as exc:
        stats["refused"] += 1
        if "\n" in str(exc):
            stats["traceback"] += 1
            kinds[f"multi-line message: {' '.join(str(exc).split())[:80]}"] += 1
    except Hang:
        stats["hang"] += 1
        kinds[f"hang in {family}: {LAST[0]}"] += 1
    except Exception as exc:  # noqa: BLE001 - counting them is the point
        stats["traceback"] += 1
        tb, ours = exc.__traceback__, None
        while tb is not None:  # the deepest frame in the toolkit's own code
            if "and_dataset" in tb.tb_frame.f_code.co_filename:
                ours = tb
            tb = tb.tb_next
        code = ours.tb_frame.f_code if ours else None
        where = f"{Path(code.co_filename).name}:{ours.tb_lineno}" if ours else "?"
        what = " ".join(str(exc).split())[:70]
        kinds[f"{family}: {type(exc).__name__} at {where}: {what} ({LAST[0]})"] += 1
    if watch(root, out) != before:
        stats["outside"] += 1
        changed = sorted(
            str(p.relative_to(root)) for p, v in watch(root, out).items() ^ before.items()
        )
        kinds[f"changed outside the output ({family}: {LAST[0]}): {changed[:3]}"] += 1
    stats["cases"] += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=600, help="mutated inputs in all")
    ap.add_argument("--minutes", type=float, default=None, help="stop after this long")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per case (a hang)")
    ap.add_argument("--families", default="release,work,dataset")
    args = ap.parse_args()
    families = args.families.split(",")
    rng = random.Random(args.seed)
    stats = {f: collections.Counter() for f in families}
    kinds: collections.Counter = collections.Counter()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="and-fuzz-") as tmp:
        root = Path(tmp)
        (root / "sentinel").mkdir()
        (root / "sentinel/secret.bin").write_bytes(os.urandom(4096))
        make_bases(root)
        setup = time.perf_counter() - start
        n = 0
        while n < args.cases:
            if args.minutes is not None and time.perf_counter() - start > 60 * args.minutes:
                break
            family = families[n % len(families)]
            t0 = time.perf_counter()
            one_case(root, family, rng, args.timeout, stats[family], kinds)
            stats[family]["seconds"] += time.perf_counter() - t0
            n += 1
    total = time.perf_counter() - start
    cols = ["cases", "ok", "refused", "traceback", "hang", "outside", "skipped"]
    print(f"fuzz: seed {args.seed}, {n} mutated inputs, {total:.0f} s ({setup:.0f} s set-up), "
          f"timeout {args.timeout:g} s per case")  # fmt: skip
    print("| family | " + " | ".join(cols) + " | s/case |")
    print("|" + " --- |" * (len(cols) + 2))
    for f in families:
        s = stats[f]
        per = s["seconds"] / max(1, s["cases"] + s["skipped"])
        print(f"| {f} | " + " | ".join(str(s[c]) for c in cols) + f" | {per:.3f} |")
    bad = {k: v for k, v in kinds.items() if v}
    for kind, count in sorted(bad.items(), key=lambda kv: -kv[1])[:30]:
        print(f"  {count:5d}  {kind}")
    if any(stats[f][c] for f in families for c in ("traceback", "hang", "outside")):
        sys.exit(1)


if __name__ == "__main__":
    main()
