"""Deployment API: a trained LookOut model on frames and poses as they arrive.

``LookOutPredictor.push(frame)`` takes one frame at a time, at any rate (times in ns):
an already undistorted, upright pinhole frame (the ingested recordings' kind: RGB array
or its JPEG bytes) with its intrinsics ``K`` and head pose ``world_T_camera`` (camera X
right, Y down, Z forward; world metric with gravity ``gravity_world``). It keeps the
frames of the last ``(T1 - 1) * step_s`` seconds and, once it holds T1 frames at the clip
step (each the frame nearest to ``t_newest - k * step_s``, within ``tolerance_s``), builds
the model's input exactly as the dataset and loader do (canonical frame of the newest
frame, frames resized to the model's size with K scaled) and returns a ``Prediction``:
future head poses in the world and canonical frames and the controller commands
(``and_dataset.lookout.deploy.commands``). ``frames_from_ingested`` replays an ingested recording.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.canonical import to_canonical
from and_dataset.geometry.rotations import rotation_6d_to_matrix
from and_dataset.geometry.se3 import make_T
from and_dataset.ingest.ingested import IngestedRecording
from and_dataset.loader.frame_cache import decode_resized, to_chw
from and_dataset.lookout.deploy import inputs
from and_dataset.lookout.deploy.commands import Commands, velocity_commands
from and_dataset.sources.timing import STEP_S, TOLERANCE

MPS_GRAVITY = (0.0, 0.0, -9.81)  # MPS worlds are Z up


@dataclass(frozen=True)
class Frame:
    """One undistorted upright frame: ``image`` (H, W, 3) uint8 RGB or JPEG bytes of it."""

    t_ns: int
    image: np.ndarray | bytes
    K: np.ndarray  # (3, 3) intrinsics of ``image`` (pixel centres at integer coordinates)
    world_T_camera: np.ndarray  # (4, 4)
    size: tuple[int, int] | None = None  # (W, H); needed for JPEG bytes
    gravity_world: np.ndarray | None = None  # (3,); None: the predictor's
    source: Path | str | None = None  # where the frame came from, named in its errors


@dataclass(frozen=True)
class Prediction:
    """The model's output for the clip ending at ``t_ns`` (its newest frame)."""

    t_ns: int
    past_t_ns: np.ndarray  # (T1,) times of the frames the model saw
    future_t_ns: np.ndarray  # (T2,) anchor + k * step
    canon_T_future: np.ndarray  # (T2, 4, 4) future head poses, canonical frame
    world_T_future: np.ndarray  # (T2, 4, 4) the same in the world
    world_T_canon: np.ndarray  # (4, 4)
    commands: Commands


@dataclass
class _Stored:
    t_ns: int
    image: np.ndarray  # (3, S, S) uint8
    K: np.ndarray  # (3, 3) of the resized frame
    world_T_camera: np.ndarray
    gravity_world: np.ndarray
    feat: torch.Tensor | None = None  # (C, h, w) backbone features, computed once


def resize_frame(frame: Frame, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(image (S, S, 3) uint8 RGB, K (3, 3))`` as the loader resizes stored frames."""
    if isinstance(frame.image, bytes | bytearray | memoryview):
        if frame.size is None:
            raise AndError("a JPEG frame needs its size (W, H)")
        W, H = frame.size
        K = inputs.check_K(frame.K, W, H, frame.source)
        rgb, pin = decode_resized(bytes(frame.image), W, H, K, size, frame.source)
        return rgb, pin.K
    img = np.asarray(frame.image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or 0 in img.shape:
        raise AndError(
            f"a frame must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}", frame.source
        )
    H, W = img.shape[:2]
    K = inputs.check_K(frame.K, W, H, frame.source)
    pin = Pinhole(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    if (W, H) != (size, size):
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
        pin = pin.scaled(size, size)
    return img, pin.K


class LookOutPredictor:
    """Streams frames into a LookOut model (see the module docstring)."""

    def __init__(
        self,
        model: torch.nn.Module,
        step_s: float = STEP_S,
        gravity_world=MPS_GRAVITY,
        tolerance_s: float | None = None,
        command_steps: int = 1,
        device: str = "cpu",
    ):
        self.model, self.cfg = model, model.cfg
        if self.cfg.occupancy:
            raise AndError("LookOutPredictor does not feed point clouds (model.occupancy)")
        if getattr(self.cfg, "depth", False):
            raise AndError("LookOutPredictor does not feed depth maps (model.depth)")
        step_s = inputs.check_step_s(step_s)
        self.step_ns = int(round(step_s * 1e9))
        tol = TOLERANCE * step_s if tolerance_s is None else tolerance_s
        self.tolerance_ns = int(round(inputs.check_tolerance_s(tol, step_s) * 1e9))
        self.gravity_world = inputs.check_gravity(gravity_world)
        self.command_steps = inputs.check_command_steps(command_steps, self.cfg.T2)
        self.device = inputs.check_device(device)
        self.model.eval().to(self.device)
        self._frames: deque[_Stored] = deque()

    @classmethod
    def from_run(cls, run: Path | str, device: str = "cpu", **kw) -> LookOutPredictor:
        """A predictor for a run folder of ``and-train fit`` (its ``last.pt``) or a
        checkpoint inside one (``run_predictor.load_run``)."""
        from and_dataset.lookout.deploy.run_predictor import load_run

        return cls(load_run(run, device).model, device=device, **kw)

    @property
    def span_ns(self) -> int:
        return (self.cfg.T1 - 1) * self.step_ns

    def add(self, frame: Frame) -> None:
        """Keep ``frame`` (resized now) and forget frames too old for any future clip."""
        t = inputs.check_t_ns(frame.t_ns, frame.source)
        if self._frames and t <= self._frames[-1].t_ns:
            raise AndError(
                f"frame times must increase: {t} after {self._frames[-1].t_ns}", frame.source
            )
        P = inputs.check_pose(frame.world_T_camera, frame.source)
        img, K = resize_frame(frame, self.cfg.image_size)
        g = self.gravity_world
        if frame.gravity_world is not None:
            g = inputs.check_gravity(frame.gravity_world, "Frame.gravity_world")
        self._frames.append(_Stored(t, img.transpose(2, 0, 1).copy(), K, P, g))
        while self._frames[0].t_ns < t - self.span_ns - self.tolerance_ns:
            self._frames.popleft()

    def _picks(self) -> list[_Stored] | None:
        """The T1 frames of the clip ending at the newest frame, or None if some is missing."""
        if not self._frames:
            return None
        times = np.array([f.t_ns for f in self._frames])
        newest = times[-1]
        picks = []
        for k in range(self.cfg.T1 - 1, -1, -1):
            target = newest - k * self.step_ns
            j = int(np.argmin(np.abs(times - target)))
            if abs(times[j] - target) > self.tolerance_ns or (picks and j <= picks[-1]):
                return None
            picks.append(j)
        return [self._frames[j] for j in picks]

    def ready(self) -> bool:
        return self._picks() is not None

    def inputs(self, normalize: bool = True) -> dict | None:
        """The model's input for the newest clip (one sample, the loader's keys), or None."""
        picks = self._picks()
        return None if picks is None else self._inputs(picks, normalize)

    def _inputs(self, picks: list[_Stored], normalize: bool | None) -> dict:
        """Model inputs of ``picks``; ``normalize=None``: without images."""
        T1 = self.cfg.T1
        poses = np.stack([f.world_T_camera for f in picks])
        try:
            canon_T_camera, world_T_canon = to_canonical(poses, T1 - 1, picks[-1].gravity_world)
        except ValueError as exc:
            raise AndError(f"no canonical frame at t={picks[-1].t_ns} ns ({exc})") from exc
        out = {
            "K": torch.from_numpy(np.stack([f.K for f in picks]).astype(np.float32)),
            "past_poses": torch.from_numpy(canon_T_camera.astype(np.float32)),
            "t_ns": torch.tensor([f.t_ns for f in picks], dtype=torch.int64),
            "world_T_canon": world_T_canon,
        }
        if normalize is not None:
            out["images"] = to_chw(np.stack([f.image for f in picks]), normalize)  # T1, 3, S, S
        return out

    @torch.no_grad()
    def predict(self, goal_world: np.ndarray | None = None) -> Prediction | None:
        """Future poses for the clip ending at the newest frame (None until T1 are held)."""
        due = self._due(goal_world)
        return None if due is None else self._run([due])[0]

    @torch.no_grad()
    def stream(
        self, frames: Iterable[Frame], goal_world: np.ndarray | None = None, batch_size: int = 8
    ) -> Iterator[Prediction]:
        """``push`` over ``frames`` (a recording replayed), the model run on up to
        ``batch_size`` due clips at a time: the same predictions, in order, at a fraction of
        the per-clip cost of one call per frame."""
        if batch_size < 1:
            raise AndError(f"batch_size must be at least 1, got {batch_size}")
        due: list = []
        for frame in frames:
            self.add(frame)
            one = self._due(goal_world)
            if one is not None:
                due.append(one)
            if len(due) >= batch_size:
                yield from self._run(due)
                due = []
        if due:
            yield from self._run(due)

    def _due(self, goal_world) -> tuple[dict, dict] | None:
        """The model input of the clip ending at the newest frame (one sample, no batch
        axis; features computed) and what its Prediction needs, or None."""
        picks = self._picks()
        if picks is None:
            return None
        x = self._inputs(picks, normalize=None)
        world_T_canon = x.pop("world_T_canon")
        t_ns = x.pop("t_ns")
        self._encode(picks)
        sample = {k: v.to(self.device) for k, v in x.items()}
        sample["feats"] = torch.stack([f.feat for f in picks])  # T1, C, h, w
        if self.cfg.goal:
            if goal_world is None:
                raise AndError("this model is goal-conditioned: pass goal_world (3,)")
            goal = inputs.check_goal(goal_world)
            g = np.linalg.inv(world_T_canon) @ np.append(goal, 1.0)
            sample["goal"] = torch.tensor(g[:3], dtype=torch.float32, device=self.device)
        return sample, {"t_ns": t_ns, "world_T_canon": world_T_canon}

    def _run(self, due: list[tuple[dict, dict]]) -> list[Prediction]:
        """One model call for the due clips; their Predictions in the same order."""
        batch = {k: torch.stack([d[0][k] for d in due]) for k in due[0][0]}
        nine = self.model(batch).double().cpu().numpy()  # B, T2, 9
        if not np.isfinite(nine).all():
            bad = next(
                d[1]["t_ns"][-1]
                for d, n9 in zip(due, nine, strict=True)
                if not np.isfinite(n9).all()
            )
            raise AndError(
                f"the model's prediction for the clip ending at t={int(bad)} ns is not finite "
                "(NaN or infinite): its weights or this clip's inputs are damaged"
            )
        dt_ns = np.arange(1, self.cfg.T2 + 1, dtype=np.int64) * self.step_ns
        out = []
        for (_, meta), n9 in zip(due, nine, strict=True):
            canon = make_T(rotation_6d_to_matrix(n9[:, 3:]), n9[:, :3])
            t_ns, world_T_canon = int(meta["t_ns"][-1]), meta["world_T_canon"]
            out.append(
                Prediction(
                    t_ns=t_ns,
                    past_t_ns=meta["t_ns"].numpy(),
                    future_t_ns=t_ns + dt_ns,
                    canon_T_future=canon,
                    world_T_future=world_T_canon[None] @ canon,
                    world_T_canon=world_T_canon,
                    commands=velocity_commands(canon, dt_ns * 1e-9, self.command_steps),
                )
            )
        return out

    def _encode(self, picks: list[_Stored]) -> None:
        """Backbone features of the picked frames that have none yet (each frame once: the
        backbone sees one frame at a time, so a frame's features do not depend on its clip)."""
        todo = [j for j, f in enumerate(picks) if f.feat is None]
        if todo:
            images = to_chw(np.stack([picks[j].image for j in todo]), True)  # n, 3, S, S
            feats = self.model.encode_frames(images[None].to(self.device))[0]
            for j, feat in zip(todo, feats, strict=True):
                picks[j].feat = feat

    def push(self, frame: Frame, goal_world: np.ndarray | None = None) -> Prediction | None:
        """``add`` then ``predict``: the prediction at this frame, once enough are held."""
        self.add(frame)
        return self.predict(goal_world)


def frames_from_ingested(ing: IngestedRecording, jpeg: bool = True) -> Iterator[Frame]:
    """The posed frames of an ingested recording in time order (JPEG bytes or RGB arrays),
    each naming its frame file in errors (``Frame.source``)."""
    K, size = ing.K, (int(ing.camera["width"]), int(ing.camera["height"]))
    P, g, valid = ing.world_T_camera, ing.gravity_world, ing.pose_valid
    for i in np.flatnonzero(valid).tolist():
        path = ing.image_path(i)
        if jpeg:
            try:
                image = path.read_bytes()
            except OSError as exc:
                raise InputError("frame image missing or unreadable", path) from exc
        else:
            image = ing.image(i)
        yield Frame(int(ing.t_ns[i]), image, K, P[i], size, g[i], path)


def clip_step_s(dataset_root: Path | str) -> float:
    """The time between clip frames of a dataset (median over its clips), seconds."""
    from and_dataset.shards.reader import AndDataset, fixed_to_numpy

    ds = AndDataset(dataset_root)
    t = fixed_to_numpy(ds.clips(None, columns=["t_ns"])["t_ns"], (ds.T,))
    if len(t) == 0:
        raise InputError("the dataset has no clips to read the clip step from", dataset_root)
    return float(np.median(np.diff(t, axis=1))) * 1e-9
