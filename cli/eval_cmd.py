"""``and-train eval``: the paper's metrics for baselines (and trained models) on a split."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import (
    FiniteRange,
    command_line,
    dataset_input,
    on_interrupt,
    user_errors,
)
from and_dataset.core.errors import AndError
from and_dataset.lookout.evaluate.astar import MIN_CELL_M, AStarConfig

A = AStarConfig()


# A* cells of at least 1 cm: a clip's grid (its path plus 3 m around) stays near 10^6 cells
# (a 1e-9 m cell asked numpy for an array too big to exist).
CELL = FiniteRange(min=MIN_CELL_M)
FINITE_NON_NEGATIVE = FiniteRange(min=0)


@click.command("eval")
@dataset_input("data", "Dataset folder (and-build segment output)")
@click.option("--split", default="test", help="Split to evaluate (held-out locations).")
@click.option(
    "--methods",
    default="const_vel,lin_ext,astar_lin_ext,gt",
    help="Comma-separated methods: const_vel, lin_ext, astar_lin_ext, line_goal, gt, "
    "run:RUN_DIR, and "
    "on synthetic recordings oracle (their futures re-walked, docs/metrics.md).",
)
@click.option(
    "--out",
    "-o",
    required=True,
    type=click.Path(path_type=Path),
    help="Output folder: results.json, results.md, results.csv, predictions/.",
)
@click.option("--overwrite", is_flag=True, help="Replace an earlier evaluation in --out.")
@click.option(
    "--people",
    default=None,
    help="People for Col_dyn: synthetic:RECORDINGS_DIR (exact, synthetic recordings) or "
    "depth-mask:DIR (your depth + mask files, docs/metrics.md). Without it Col_dyn is empty.",
)
@click.option(
    "--dyn-variant",
    type=click.Choice(["distance", "depth"]),
    default="distance",
    help="Col_dyn: 3D distance from the predicted head to the nearest person point, or the "
    "smallest person depth seen from the predicted camera.",
)
@click.option(
    "--rot-form",
    type=click.Choice(["transpose", "paper-literal"]),
    default="transpose",
    help="L1_rot: ||R^T R_hat - I||_1 (zero at the truth) or the paper's printed "
    "||R R_hat - I||_1.",
)
@click.option(
    "--astar-cell",
    type=CELL,
    default=None,
    help="A* grid cell, m: the model's XZ voxel. Default: model.voxel_m of the run:RUN_DIR "
    f"methods (they must agree), else its default ({A.cell_m:g} m); at least 0.01.",
)
@click.option(
    "--astar-clearance",
    type=FINITE_NON_NEGATIVE,
    default=A.clearance_m,
    show_default=True,
    help="A*: the body's radius, m; cells nearer a point than this are blocked.",
)
@click.option(
    "--astar-comfort",
    type=FINITE_NON_NEGATIVE,
    default=A.comfort_weight,
    show_default=True,
    help=f"A*: extra cost per metre within {A.comfort_m:g} m of a point (the largest "
    "Col_stt radius); 0: none.",
)
@click.option(
    "--max-speed",
    default=A.max_speed_mps,
    type=FINITE_NON_NEGATIVE,
    help="A*: human maximum speed, m/s (0: no limit).",
)
@click.option(
    "--oracle-samples",
    default=16,
    type=click.IntRange(1, 1024),
    help="oracle: futures re-walked per clip (their per-step median is its prediction; "
    "at most 1024).",
)
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@on_interrupt(
    lambda p, kept: (
        f"nothing was written to {p['out']} (an evaluation already there stays); "
        f"evaluate again with: {command_line()}"
    )
)
def eval_(
    data,
    split,
    methods,
    out,
    overwrite,
    people,
    dyn_variant,
    rot_form,
    astar_cell,
    astar_clearance,
    astar_comfort,
    max_speed,
    oracle_samples,
    quiet,
):
    """Evaluate methods on a split with the paper's metrics (L1_trans, L1_rot, Col_stt_k,
    Col_dyn_k) and print the paper's Table 1 layout."""
    from and_dataset.core.atomic import refuse_overlap
    from and_dataset.lookout.evaluate.evaluation import EvalSet, evaluate, make_predictor
    from and_dataset.lookout.evaluate.people import people_provider
    from and_dataset.lookout.evaluate.report import check_out, results_md, write_results

    specs = [m.strip() for m in methods.split(",") if m.strip()]
    if not specs:
        raise AndError("--methods is empty")
    refuse_overlap(out, eval_inputs(data, specs, people))
    check_out(out, overwrite)
    evalset = EvalSet(data, split)
    uses_astar = any(s.partition(":")[0] == "astar_lin_ext" for s in specs)
    options = {
        "astar": AStarConfig(
            cell_m=astar_cell
            if astar_cell is not None
            else (model_cell_m(specs) if uses_astar else A.cell_m),
            clearance_m=astar_clearance,
            comfort_weight=astar_comfort,
            max_speed_mps=max_speed if max_speed and max_speed > 0 else None,
        ),
        "oracle_samples": oracle_samples,
    }
    if people and people.startswith("synthetic:"):  # the oracle re-walks these recordings
        options["synthetic_root"] = people.partition(":")[2]
    predictors = [make_predictor(s, evalset, options) for s in specs]
    result = evaluate(
        evalset,
        predictors,
        people=people_provider(people, evalset),
        rot_form=rot_form,
        dyn_variant=dyn_variant,
        progress=not quiet,
    )
    write_results(result, out, overwrite=overwrite)
    click.echo(results_md(result).split("\n## ")[0].rstrip())
    click.echo(f"written {out}")


def model_cell_m(specs: list[str]) -> float:
    """The XZ voxel size of the ``run:RUN_DIR`` methods' models (the default without any);
    one below the A* grid's smallest cell is refused."""
    from and_dataset.lookout.deploy.run_predictor import run_config

    sizes = {}
    for spec in specs:
        name, _, arg = spec.partition(":")
        if name == "run" and arg:
            voxel = run_config(arg)[1].voxel_m
            if voxel[0] != voxel[2]:
                raise AndError(f"{arg}: model.voxel_m {voxel} has Z != X; pass --astar-cell")
            sizes[arg] = float(voxel[2])
            if sizes[arg] < MIN_CELL_M:
                raise AndError(
                    f"{arg}: model.voxel_m X/Z {sizes[arg]:g} m is below the A* grid's smallest "
                    f"cell ({MIN_CELL_M:g} m); pass --astar-cell"
                )
    if len(set(sizes.values())) > 1:
        listed = ", ".join(f"{k} {v:g} m" for k, v in sizes.items())
        raise AndError(f"the runs' XZ voxels differ ({listed}); pass --astar-cell")
    return next(iter(sizes.values()), A.cell_m)


def eval_inputs(data: Path, specs: list[str], people: str | None) -> list[Path]:
    """What an evaluation reads, which its ``--out`` must stay out of: the dataset, the
    run folders of ``run:`` methods (a checkpoint names its run; a file that is in no run
    is named as such first) and the people folder."""
    from and_dataset.lookout.deploy.run_predictor import locate_run

    inputs = [Path(data)]
    for spec in specs:
        name, _, arg = spec.partition(":")
        if name == "run" and arg:
            run = Path(arg)
            inputs.append(locate_run(run)[0].path if run.is_file() else run)
    if people and people.partition(":")[2]:  # "kind:" alone: people_provider says so
        inputs.append(Path(people.partition(":")[2]))
    return inputs
