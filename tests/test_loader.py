"""The iterable loader: every clip once per epoch, deterministic order, workers, ranks, resume."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from scipy.special import erf  # noqa: E402

from and_dataset.clips.segment import ClipConfig  # noqa: E402
from and_dataset.geometry.camera import Pinhole  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.loader import (  # noqa: E402
    ClipDataset,
    IterableClips,
    SampleConfig,
    decode_resized,
)
from and_dataset.shards.reader import AndDataset  # noqa: E402
from and_dataset.shards.writer import SegmentConfig, build_dataset  # noqa: E402
from and_dataset.sources.vrs_mps import open_vrs_recording  # noqa: E402
from conftest import write_retimed_mps  # noqa: E402


@pytest.fixture(scope="module")
def dataset(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loader")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    ingest_recording(
        rec, tmp / "work", IngestConfig(width=256, height=256, focal=75.0), progress=False
    )
    cfg = SegmentConfig(
        clip=ClipConfig(1, 1, 0.05, 0.05),
        allow_unblurred=True,
        row_group_frames=4,
        shard_bytes=30_000,
    )  # several shards from 8 frames
    build_dataset([tmp / "work" / "aea_recording"], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


def ids(it):
    return [s["clip_id"] for s in it]


def table_ids(dataset) -> list[str]:
    """Every clip id, read from the clips tables with pyarrow."""
    files = sorted((dataset / "shards").glob("*.clips.parquet"))
    return [c for f in files for c in pq.read_table(f, columns=["clip_id"])["clip_id"].to_pylist()]


def test_several_shards(dataset):
    assert len(list((dataset / "shards").glob("*.clips.parquet"))) >= 3


def test_epoch_covers_every_clip_once_and_is_deterministic(dataset):
    it = IterableClips(dataset, block_clips=2, seed=7, allow_unblurred=True)
    everything = sorted(table_ids(dataset))
    first = ids(it)
    assert sorted(first) == everything and len(first) == 7
    assert ids(IterableClips(dataset, block_clips=2, seed=7, allow_unblurred=True)) == first
    it.set_epoch(1)
    second = ids(it)
    assert sorted(second) == everything and second != first


def test_workers_split_the_epoch(dataset):
    it = IterableClips(dataset, block_clips=2, seed=3, allow_unblurred=True)
    loader = torch.utils.data.DataLoader(it, batch_size=None, num_workers=2)
    got = [s["clip_id"] for s in loader]
    assert sorted(got) == sorted(table_ids(dataset)) and len(got) == 7


def test_ranks_are_disjoint_and_even(dataset):
    def part(rank, even):
        return ids(
            IterableClips(
                dataset,
                block_clips=2,
                seed=1,
                rank=rank,
                world_size=2,
                even_ranks=even,
                allow_unblurred=True,
            )
        )

    even = [part(r, True) for r in range(2)]
    assert [len(p) for p in even] == [3, 3] and not set(even[0]) & set(even[1])
    whole = [part(r, False) for r in range(2)]
    assert sorted(whole[0] + whole[1]) == sorted(table_ids(dataset))


def test_resume_mid_epoch(dataset):
    it = IterableClips(dataset, block_clips=2, seed=5, allow_unblurred=True)
    it.set_epoch(2)
    full = ids(it)
    stream = iter(it)
    head = [next(stream)["clip_id"] for _ in range(3)]
    resumed = IterableClips(dataset, block_clips=2, seed=5, allow_unblurred=True)
    resumed.load_state_dict(it.state_dict())
    assert head + ids(resumed) == full


def _reference_frames(dataset, size: int) -> dict[tuple[str, int], np.ndarray]:
    """Every stored frame decoded in full by OpenCV and area-resized: (S, S, 3) RGB."""
    out = {}
    for f in sorted((dataset / "shards").glob("*.frames.parquet")):
        t = pq.read_table(f, columns=["recording_id", "frame_index", "jpeg"])
        for rec, idx, jpeg in zip(*(t[c].to_pylist() for c in t.column_names), strict=True):
            bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            small = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA)
            out[(rec, idx)] = cv2.cvtColor(small, cv2.COLOR_BGR2RGB)
    return out


def test_samples_are_the_stored_frames_and_poses(dataset):
    """Images against an independent full decode + resize; poses against the clips table."""
    S = 112
    ref = _reference_frames(dataset, S)
    table = {r["clip_id"]: r for r in AndDataset(dataset).clips().to_pylist()}
    raw = IterableClips(dataset, config=SampleConfig(image_size=S), allow_unblurred=True)
    normed = ClipDataset(
        dataset, config=SampleConfig(image_size=S, normalize=True), allow_unblurred=True
    )
    normed_by_id = {normed[i]["clip_id"]: normed[i] for i in range(len(normed))}
    diffs = []
    for s in raw:
        row = table[s["clip_id"]]
        want = ref[(row["recording_id"], row["frame_indices"][0])]
        got = s["images"][0].numpy().transpose(1, 2, 0)
        diffs.append(np.abs(got.astype(int) - want.astype(int)))
        poses = np.asarray(row["canon_T_camera"], np.float32).reshape(-1, 4, 4)
        assert np.array_equal(s["past_poses"].numpy(), poses[:1])
        assert np.array_equal(s["future_poses"].numpy(), poses[1:])
        assert np.allclose(s["goal"].numpy(), row["goal"])
        x = normed_by_id[s["clip_id"]]["images"]  # float32 (x / 255 - mean) / std
        std, mean = torch.tensor([0.229, 0.224, 0.225]), torch.tensor([0.485, 0.456, 0.406])
        back = (x * std[:, None, None] + mean[:, None, None]) * 255  # ImageNet statistics
        assert x.dtype == torch.float32 and torch.allclose(back, s["images"].float(), atol=1e-3)
    diffs = np.stack(diffs)
    # DCT-scaled decode (256 -> 128 px in the decoder, then area) vs full decode + area:
    # measured mean 0.58, 99th percentile 6, max 24 (8-bit levels); a 1 px shift: mean 3.2.
    stats = diffs.mean(), np.percentile(diffs, 99), diffs.max()
    assert stats[0] < 0.8 and stats[1] <= 8 and stats[2] <= 32, stats


@pytest.fixture(scope="module")
def one_group(dataset, tmp_path_factory):
    """The same clips in one shard of one 8-frame row group."""
    cfg = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)
    out = tmp_path_factory.mktemp("one_group") / "ds"
    build_dataset([dataset.parent / "work" / "aea_recording"], out, cfg, progress=False)
    return out


@pytest.mark.parametrize("layout", ["one_group", "dataset"])
def test_a_shuffled_clip_decodes_its_own_frames_only(layout, request, monkeypatch):
    """A map-style read decodes the frames its clip names, not the rest of their row
    group, and no frame of a shard twice while it is cached."""
    dataset = request.getfixturevalue(layout)
    from and_dataset.loader import frame_cache

    decoded = []
    real = frame_cache.decode_resized

    def counted(jpeg, width, height, K, size, where=None):
        decoded.append(where)
        return real(jpeg, width, height, K, size, where)

    monkeypatch.setattr(frame_cache, "decode_resized", counted)
    ds = ClipDataset(
        dataset, config=SampleConfig(image_size=32, future_images=True), allow_unblurred=True
    )
    seen = set()
    for i in np.random.default_rng(0).permutation(len(ds)).tolist():
        s = ds[i]
        shard = int(ds.index.shard[i])  # a frame two shards' clips use is in both
        frames = {(shard, s["recording_id"], f) for f in s["frame_indices"].tolist()}
        new = decoded[len(seen) :]
        assert len(new) == len(frames - seen), (i, new)
        seen |= frames
    assert len(decoded) == len(set(decoded)) == len(seen)


def test_a_dataset_opened_by_a_relative_path_reads_after_a_chdir(dataset, monkeypatch):
    monkeypatch.chdir(dataset.parent)
    ds = ClipDataset(dataset.name, config=SampleConfig(image_size=32), allow_unblurred=True)
    monkeypatch.chdir("/")
    want = ClipDataset(dataset, config=SampleConfig(image_size=32), allow_unblurred=True)[0]
    assert torch.equal(ds[0]["images"], want["images"])


def test_unblurred_dataset_is_refused_without_opt_in(dataset):
    from and_dataset.core.errors import AndError

    with pytest.raises(AndError, match="8 frames have no blur record"):
        ClipDataset(dataset)
    with pytest.raises(AndError, match="allow_unblurred=True"):
        IterableClips(dataset)


def test_optional_fields(dataset):
    """Point crop in the canonical frame (from the recording's cloud), gaze, future frames."""
    import numpy as np

    from and_dataset.geometry.se3 import transform_points
    from and_dataset.shards.reader import AndDataset

    cfg = SampleConfig(points=2048, points_radius_m=3.0, gaze=True, future_images=True)
    ds = ClipDataset(dataset, config=cfg, allow_unblurred=True)
    s = ds[2]
    assert s["future_images"].shape == (1, 3, 224, 224)
    assert s["gaze"].shape == (1, 3) and torch.isfinite(s["gaze"][:, :2]).all()
    pts, mask = s["points"].numpy(), s["points_mask"].numpy()
    assert pts.shape == (2048, 3) and 0 < mask.sum() <= 2048
    kept = pts[mask].astype(np.float64)
    assert np.hypot(kept[:, 0], kept[:, 2]).max() <= 3.0 + 1e-5
    assert not pts[~mask].any()
    cloud = AndDataset(dataset).points("aea_recording").astype(np.float64)
    back = transform_points(ds.index.world_T_canon[2], kept)
    nearest = np.min(np.linalg.norm(back[:50, None] - cloud[None], axis=2), axis=1)
    assert nearest.max() < 1e-4  # every cropped point is a point of the recording


def _spots(width: int, height: int, uv: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian spots at sub-pixel centres ``uv`` (N, 2), integrated over each pixel.

    Pixel (i, j) covers [i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]: integer coordinates are
    pixel centres, the convention of ``Pinhole.project``. Peak about 1, (H, W) float.
    """
    ex, ey = np.arange(width + 1) - 0.5, np.arange(height + 1) - 0.5
    img = np.zeros((height, width))
    for u, v in uv:
        gx = np.diff(erf((ex - u) / (np.sqrt(2) * sigma))) / 2
        gy = np.diff(erf((ey - v) / (np.sqrt(2) * sigma))) / 2
        img += np.outer(gy, gx) * 2 * np.pi * sigma**2
    return img


def _centroids(gray: np.ndarray, near: np.ndarray, radius: float) -> np.ndarray:
    """Intensity centroids (N, 2) of the spots in windows of ``radius`` px around ``near``."""
    out = []
    for u, v in near:
        x0, y0 = round(u - radius), round(v - radius)
        win = gray[y0 : round(v + radius) + 1, x0 : round(u + radius) + 1]
        yy, xx = np.mgrid[y0 : y0 + win.shape[0], x0 : x0 + win.shape[1]]
        out.append(((win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()))
    return np.array(out)


@pytest.mark.parametrize(
    "width,height,size",
    [
        (512, 512, 224),  # decoder 1/2 (256 px), then area 256 -> 224
        (512, 512, 128),  # decoder 1/4 alone
        (512, 512, 64),  # decoder 1/8 alone
        (1024, 1024, 224),  # decoder 1/4, then area
        (512, 512, 300),  # area alone
        (640, 480, 200),  # area alone, anisotropic (non-square stored frame)
    ],
)
def test_resized_intrinsics_find_a_drawn_spot(width, height, size):
    """A spot drawn on a 3D point's ray is found, after the loader's decode and resize,
    where the resized intrinsics project that point (the pixel-centre convention)."""
    rng = np.random.default_rng(width + size)
    full = Pinhole(width, height, 150.0, 160.0, width / 2 + 3.3, height / 2 - 2.7)
    sigma_out = 2.0  # px, after resizing
    sigma = sigma_out * min(width, height) / size
    grid = np.linspace(0.2, 0.8, 3)
    uv = np.array([(a * width, b * height) for a in grid for b in grid])
    uv += rng.uniform(-0.5, 0.5, uv.shape)  # sub-pixel centres
    depth = rng.uniform(1.0, 5.0, (len(uv), 1))
    xyz = np.column_stack([(uv - [full.cx, full.cy]) / [full.fx, full.fy], np.ones(len(uv))])
    xyz *= depth  # points on the spots' rays
    level = np.clip(np.round(16 + 200 * _spots(width, height, uv, sigma)), 0, 255)
    gray8 = level.astype(np.uint8)
    # The experiment resolves its own spots in the full frame (renderer + centroid).
    # (measured at most 0.0063 px: 8-bit levels).
    assert np.abs(_centroids(level - 16, uv, 5 * sigma) - uv).max() < 0.01
    ok, jpeg = cv2.imencode(".jpg", cv2.merge([gray8] * 3), [cv2.IMWRITE_JPEG_QUALITY, 90])
    K = np.array([[full.fx, 0, full.cx], [0, full.fy, full.cy], [0, 0, 1]])
    rgb, small = decode_resized(jpeg.tobytes(), width, height, K, size)
    assert rgb.shape == (size, size, 3) and (small.width, small.height) == (size, size)
    want = small.project(xyz)
    found = _centroids(rgb[..., 1].astype(np.float64) - 16, want, 5 * sigma_out)
    # Measured: at most 0.018 px off over these cases (JPEG q90, 8-bit levels); without
    # the half-pixel term the projections would be 0.2-0.44 px away from the spots.
    assert np.abs(found - want).max() < 0.03, np.abs(found - want).max()
