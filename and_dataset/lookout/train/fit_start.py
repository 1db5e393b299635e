"""What ``and-train fit`` and ``cache-features`` check before writing anything (the privacy
guard is ``shards.privacy.check_blurred``): every shard file's checksum, once per start, and on
``--resume`` the run's saved configuration."""

from __future__ import annotations

from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.untrusted import read_regular
from and_dataset.lookout.train import runs
from and_dataset.lookout.train.config import RESUMABLE_KEYS, diff
from and_dataset.shards.reader import AndDataset


def check_checksums(data: Path | str) -> int:
    """Every shard and meta file against the sizes and sha256 of ``meta/shards.json``
    (``and-build validate``'s first class); returns the files checked (0 for a remote
    root, whose files are not read whole)."""
    from and_dataset.shards.validate import _check_files

    if "://" in str(data):
        return 0
    ds = AndDataset(data)
    problems = _check_files(ds)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(
            f"{problems[0]}{more}; the dataset is damaged: `and-build validate` lists every "
            "problem, rebuild it with `and-build segment`",
            ds.root,
        )
    return len(ds.files)


def resolve_resume(out: Path | str, sets=()):
    """On ``--resume``: the run's saved config, with ``--set`` only of bookkeeping keys."""
    from and_dataset.lookout.train.config import apply_sets, read_toml, resolve

    runs.check_folder(out, resume=True, overwrite=False)  # names what is missing
    run = runs.RunFolder(out)
    expected = run.info().get("config_sha256")  # runs started before it was kept: none
    found = sha256_bytes(read_regular(run.config, 2**20))  # never blocks on a FIFO
    if expected is not None and found != expected:
        raise InputError(
            "was changed since the run started; a resumed run keeps its configuration "
            "(restore it, or start a new run; bookkeeping keys go through --set)",
            run.config,
        )
    saved = read_toml(run.config)
    old_train, old_model = resolve(saved)
    train, model = resolve(apply_sets(saved, sets))
    changed = diff(old_train, train, "train") + diff(old_model, model, "model")
    bad = [k for k in changed if k.startswith("model.") or k[len("train.") :] not in RESUMABLE_KEYS]
    if bad:
        raise InputError(
            f"a resumed run keeps its configuration; cannot change {', '.join(bad)} "
            f"(changeable: {', '.join('train.' + k for k in sorted(RESUMABLE_KEYS))})",
            out,
        )
    return train, model
