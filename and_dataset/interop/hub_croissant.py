"""The MLCommons Croissant 1.1 description (``croissant.json``) of a hub export.

One ``cr:FileObject`` per data file (relative ``contentUrl``, its sha256 from
``meta/shards.json``), one ``cr:FileSet`` per table, and the record sets ``clips``,
``frames`` and ``points`` with a field per column (types and shapes from the dataset's
``schemas/and_shard.v1.json``; arrays as ``isArray`` with ``arrayShape``), ``points``
keyed by the recording its file is named after, and ``splits`` (``cr:Split``) that the
clips' ``split`` field references. Privacy goes in the RAI fields.
"""

from __future__ import annotations

import json
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.core.version import __version__
from and_dataset.shards.meta import schema_problems
from and_dataset.shards.reader import AndDataset

CONFORMS_TO = "http://mlcommons.org/croissant/1.1"
PARQUET = "application/x-parquet"
CONTEXT = {
    "@language": "en",
    "@vocab": "https://schema.org/",
    "arrayShape": "cr:arrayShape",
    "citeAs": "cr:citeAs",
    "column": "cr:column",
    "conformsTo": "dct:conformsTo",
    "containedIn": "cr:containedIn",
    "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/",
    "description": {"@container": "@language"},
    "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract",
    "field": "cr:field",
    "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet",
    "format": "cr:format",
    "includes": "cr:includes",
    "isArray": "cr:isArray",
    "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath",
    "key": "cr:key",
    "md5": "cr:md5",
    "name": {"@container": "@language"},
    "parentField": "cr:parentField",
    "path": "cr:path",
    "recordSet": "cr:recordSet",
    "references": "cr:references",
    "regex": "cr:regex",
    "repeated": "cr:repeated",
    "replace": "cr:replace",
    "samplingRate": "cr:samplingRate",
    "sc": "https://schema.org/",
    "separator": "cr:separator",
    "source": "cr:source",
    "subField": "cr:subField",
    "transform": "cr:transform",
}
DATA_TYPES = {
    "string": "sc:Text",
    "bool": "sc:Boolean",
    "int32": "cr:Int32",
    "int64": "cr:Int64",
    "float32": "cr:Float32",
    "float64": "cr:Float64",
}
IMAGES = {("frames", "jpeg"), ("frames", "depth_png")}  # bytes of an image file
CITE = (
    "@inproceedings{lookout2025, title={LookOut: Real-World Humanoid Egocentric "
    "Navigation}, booktitle={ICCV}, year={2025}}"
)


def read_schema(data: bytes, where: Path) -> dict:
    """The dataset's shard schema (``data``: the bytes of ``where``) as the Croissant
    fields need it; damaged JSON or a table without its columns is refused in one line."""
    try:
        schema = json.loads(data)
    except (ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        raise InputError(f"not valid JSON ({str(exc)[:160]})", where) from exc
    if problems := schema_problems(schema):
        raise InputError(f"{problems[0]}; copy the dataset's schema file again", where)
    for table in ("clips", "frames", "points"):
        if table not in schema["tables"]:
            raise InputError(f"has no {table} table; not an AND shard schema", where)
    return schema


def _data_type(table: str, column: dict) -> str:
    if (table, column["name"]) in IMAGES:
        return "sc:ImageObject"
    return DATA_TYPES.get(column["type"], "sc:Text")


def _field(table: str, column: dict, T: int, file_set: str) -> dict:
    field = {
        "@type": "cr:Field",
        "@id": f"{table}/{column['name']}",
        "name": column["name"],
        "description": column.get("description", column["name"]),
        "dataType": _data_type(table, column),
        "source": {"fileSet": {"@id": file_set}, "extract": {"column": column["name"]}},
    }
    if column.get("shape"):
        shape = [T if d == "T" else int(d) for d in column["shape"]]
        field["isArray"] = True
        field["arrayShape"] = ",".join(str(d) for d in shape)
    return field


def croissant(
    ds: AndDataset,
    files: list[dict],
    splits: dict[str, dict],
    license_id: str,
    name: str,
    published: str,
    schema: dict,
) -> dict:
    """The Croissant document of a hub export of ``ds`` (``files``: meta/shards.json;
    ``schema``: the exported copy of its schema file, ``read_schema``)."""
    tables = schema["tables"]
    distribution, sets = [], {}
    for entry in files:
        distribution.append({
            "@type": "cr:FileObject",
            "@id": entry["file"],
            "name": entry["file"],
            "contentUrl": entry["file"],
            "contentSize": f"{entry['bytes']} B",
            "encodingFormat": PARQUET,
            "sha256": entry["sha256"],
        })  # fmt: skip
        sets.setdefault(entry["table"], []).append(entry["file"])
    globs = {"clips": "shards/*.clips.parquet", "frames": "shards/*.frames.parquet",
             "points": "points/*.parquet"}  # fmt: skip
    for table in sets:
        distribution.append({
            "@type": "cr:FileSet",
            "@id": f"{table}-files",
            "name": f"{table}-files",
            "description": f"the {table} table's Parquet files",
            "encodingFormat": PARQUET,
            "includes": globs[table],
        })  # fmt: skip
    record_sets = [{
        "@type": "cr:RecordSet",
        "@id": "splits",
        "name": "splits",
        "description": "the dataset's splits (by location)",
        "dataType": "cr:Split",
        "key": {"@id": "splits/name"},
        "field": [{"@type": "cr:Field", "@id": "splits/name", "name": "name",
                   "description": "split name", "dataType": "sc:Text"}],
        "data": [{"splits/name": s} for s in splits],
    }]  # fmt: skip
    for table in ("clips", "frames", "points"):
        if table not in sets:
            continue
        fields = [_field(table, c, ds.T, f"{table}-files") for c in tables[table]["columns"]]
        if table == "clips":
            split = next(f for f in fields if f["name"] == "split")
            split["references"] = {"field": {"@id": "splits/name"}}
        if table == "points":
            fields.insert(0, {
                "@type": "cr:Field",
                "@id": "points/recording_id",
                "name": "recording_id",
                "description": "the recording the point belongs to (its file's name)",
                "dataType": "sc:Text",
                "source": {
                    "fileSet": {"@id": "points-files"},
                    "extract": {"fileProperty": "filename"},
                    "transform": {"regex": "^(.*)\\.parquet$"},
                },
            })  # fmt: skip
        record_sets.append({
            "@type": "cr:RecordSet",
            "@id": table,
            "name": table,
            "description": tables[table].get("row", table),
            "field": fields,
        })  # fmt: skip
    privacy = ds.info.get("privacy") or {}
    unblurred = int(privacy.get("unblurred_frames", 0))
    return {
        "@context": CONTEXT,
        "@type": "sc:Dataset",
        "conformsTo": CONFORMS_TO,
        "name": name,
        "description": (
            "Aria Navigation Dataset clips (LookOut, ICCV 2025) exported by the AND toolkit "
            f"{__version__}: upright undistorted posed frames of Project Aria recordings, "
            f"{ds.past} past + {ds.future} future frames a clip, "
            f"{ds.info['clip']['step_s']:g} s apart."
        ),
        "license": license_id,
        "datePublished": published,
        "version": ds.info["schema_version"],
        "citeAs": CITE,
        "keywords": ["Project Aria", "egocentric", "navigation", "trajectory prediction"],
        "rai:personalSensitiveInformation": (
            "Bystanders' faces (and licence plates where a plate model ran) are blurred in "
            f"the stored frames; {unblurred} frame(s) were left unblurred "
            "(meta/info.json privacy; each frame's blur_backend and blur_record)."
        ),
        "rai:dataCollection": (
            "Project Aria glasses recordings (VRS) and Machine Perception Services "
            "trajectories, ingested, blurred and cut into clips by the AND toolkit."
        ),
        "distribution": distribution,
        "recordSet": record_sets,
    }
