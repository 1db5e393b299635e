"""``and-train predict``: a run's model streamed over an ingested recording, to a CSV.

One row per frame that completes a clip: ``t_ns``, ``frame_index``, the commands
(``and_dataset.lookout.deploy.commands``), then per future step k = 1..T2: ``fk_t_ns``, the
world head position ``fk_x/y/z`` (m) and orientation quaternion ``fk_qw/qx/qy/qz``
(``world_T_camera``), and the canonical position ``fk_cx/cy/cz`` (m, X left, Y up, Z ahead).
"""

from __future__ import annotations

import csv
from pathlib import Path

from scipy.spatial.transform import Rotation
from tqdm import tqdm

from and_dataset.core.atomic import refuse_overlap
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.file_outputs import check_file_output, writing_file
from and_dataset.core.safe_files import open_temp
from and_dataset.ingest.ingested import IngestedRecording
from and_dataset.lookout.deploy.commands import FIELDS
from and_dataset.lookout.deploy.inputs import MAX_STEP_S, check_goal
from and_dataset.lookout.deploy.predictor import (
    LookOutPredictor,
    Prediction,
    clip_step_s,
    frames_from_ingested,
)
from and_dataset.lookout.train.runs import RunFolder


def run_step_s(run_dir: Path | str) -> float:
    """The clip step of the dataset a run was trained on (named in its ``run.json``)."""
    run = RunFolder(run_dir)
    data = Path(run.info().get("dataset", ""))
    if not (data / "meta" / "info.json").is_file():
        raise InputError(
            f"the run's training dataset {data} is not here to read the clip step from; "
            "pass --step-s",
            run.path,
        )
    step = clip_step_s(data)
    if not 0 < step <= MAX_STEP_S:  # NaN included; a damaged info.json
        why = f"clip step {step} s of the run's training dataset is not in (0, {MAX_STEP_S}] s"
        raise InputError(f"{why}; pass --step-s", data / "meta" / "info.json")
    return step


def header(T2: int) -> list[str]:
    cols = ["t_ns", "frame_index", *FIELDS]
    for k in range(1, T2 + 1):
        cols += [f"f{k}_{c}" for c in ("t_ns", "x", "y", "z", "qw", "qx", "qy", "qz")]
        cols += [f"f{k}_{c}" for c in ("cx", "cy", "cz")]
    return cols


def row(p: Prediction, frame_index: int) -> list:
    out = [p.t_ns, frame_index, *(f"{v:.6f}" for v in p.commands.as_dict().values())]
    quats = Rotation.from_matrix(p.world_T_future[:, :3, :3]).as_quat()  # x, y, z, w
    for k in range(len(p.future_t_ns)):
        q = quats[k]
        out.append(int(p.future_t_ns[k]))
        out += [f"{v:.6f}" for v in p.world_T_future[k, :3, 3]]
        out += [f"{v:.6f}" for v in (q[3], q[0], q[1], q[2])]
        out += [f"{v:.6f}" for v in p.canon_T_future[k, :3, 3]]
    return out


def predict_recording(
    run: Path | str,
    ing: IngestedRecording,
    out: Path | str,
    step_s: float | None = None,
    command_steps: int = 1,
    goal_world=None,
    device: str = "cpu",
    overwrite: bool = False,
    quiet: bool = True,
    batch_size: int = 8,
) -> tuple[int, float]:
    """Write the CSV (whole or not at all) for a run folder or a checkpoint in one;
    ``step_s`` None: the run's dataset's; the model runs on ``batch_size`` clips at a time
    (the same predictions as one at a time). Returns (predictions, clip step in s)."""
    from and_dataset.lookout.deploy.run_predictor import load_run, locate_run

    out = Path(out)
    check_file_output(out, overwrite, inputs=[ing.path, Path(run)])
    run_dir = locate_run(Path(run))[0].path  # a checkpoint's run folder: not a run is refused
    refuse_overlap(out, [ing.path, run_dir])  # a CSV is a foreign file in either folder
    if goal_world is not None:
        goal_world = check_goal(goal_world, "--goal")
    loaded = load_run(run, device)
    if goal_world is not None and not loaded.model_cfg.goal:
        raise InputError(
            "--goal given, but the run's model takes no goal (model.goal = false in its "
            "config.toml); drop --goal or train with --set model.goal=true",
            loaded.folder,
        )
    if goal_world is None and loaded.model_cfg.goal:
        raise InputError(
            "the run's model is goal-conditioned (model.goal = true); pass --goal x,y,z "
            "(world coordinates, metres)",
            loaded.folder,
        )
    step_s = run_step_s(loaded.folder) if step_s is None else step_s
    pred = LookOutPredictor(loaded.model, step_s=step_s, command_steps=command_steps, device=device)
    index_of = dict(zip(ing.t_ns.tolist(), ing.frame_index.tolist(), strict=True))
    n = 0
    with writing_file(out, overwrite, inputs=[ing.path, Path(run)]) as tmp:
        try:
            with open_temp(tmp, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(header(pred.cfg.T2))
                frames = tqdm(
                    frames_from_ingested(ing), total=int(ing.pose_valid.sum()), disable=quiet
                )
                for p in pred.stream(frames, goal_world, batch_size):
                    w.writerow(row(p, int(index_of[p.t_ns])))
                    n += 1
        except OSError as exc:
            raise OutputError(f"cannot write the CSV ({exc.strerror or exc})", out) from exc
        if n == 0:
            raise InputError(
                f"no prediction: the recording has no {pred.cfg.T1} posed frames "
                f"{step_s:.3f} s apart (the clip step)",
                ing.path,
            )
    return n, step_s
