"""``blur-vrs``: a blurred copy of a VRS recording, every other record unchanged.

Built on pyvrs's ``AsyncImageFilter`` (the ``vrs`` package), which copies a VRS file
record by record and hands over each image record's buffer: buffers of the selected
camera streams are decoded, blurred where faces are found and re-encoded in their own
format; all other buffers (and every non-image record: IMU, audio, calibration,
configuration, timestamps) are written back as they were. Frames in which nothing is
found are written back byte for byte.

Detection runs on the upright image: each stream's image turned by the quarter turn that
brings its image-down closest to the wearer's down, from the recording's own factory
calibration (Aria Gen1 RGB and SLAM images are stored sideways and turned 90 degrees
clockwise; an upright-mounted camera is not turned), and boxes in the log are in those
upright pixels. H.265 streams (Aria Gen2 RGB and SLAM) are decoded in record order and
blurred frames re-encoded with libx265, every one an intra frame (blur/vrs_video.py).
Streams whose images cannot be decoded (raw pixel buffers, JPEG XL, video without PyAV),
and a single JPEG/PNG frame that does not decode, stop the run before anything is
written, unless the user asks for them to be copied unblurred: the whole stream, or
that one frame (counted and logged; the stream's next frames are blurred as ever). A
truncated VRS is refused: pyvrs would copy the records it still indexes as a whole file.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from and_dataset.blur.anonymize import anonymize
from and_dataset.blur.egoblur_gen2 import camera_thresholds, keep_above
from and_dataset.blur.recording import BlurConfig
from and_dataset.blur.vrs_records import check_all_copied, open_filter
from and_dataset.blur.vrs_report import StreamReport, VrsBlurReport
from and_dataset.blur.vrs_video import VideoConfig, VideoStream, unsupported
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.file_outputs import check_file_output, writing_file
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.core.safe_files import held_name, open_temp
from and_dataset.geometry.camera import turn_image, upright_turn

RGB_TYPE = 214  # camera-rgb
SLAM_TYPE = 1201  # camera-slam-left / -right (Gen2: four of them)
DECODABLE = {"jpg": ".jpg", "png": ".png"}
SHORT_TURNS = {0: "as stored", 90: "cw90", 180: "180", 270: "ccw90"}  # in the log


class _Undecodable(Exception):
    """The stream's format cannot be decoded here: the whole stream is concerned."""


class _BadFrame(Exception):
    """One buffer of a decodable format did not decode: that frame only."""


def _selected(type_id: int, slam: bool) -> bool:
    return type_id == RGB_TYPE or (slam and type_id == SLAM_TYPE)


def _selected_frames(source: Path, slam: bool) -> int:
    """Data records of the selected streams (for the progress bar)."""
    import pyvrs

    with capture_native_stderr():
        reader = pyvrs.SyncVRSReader(str(source))
        ids = [s for s in reader.stream_ids if _selected(int(s.split("-")[0]), slam)]
        total = sum(reader.get_records_count(s, pyvrs.RecordType.DATA) for s in ids)
        reader.close()
    return total


def stream_turns(source: Path, slam: bool) -> dict[str, int]:
    """Clockwise upright turn of each selected camera stream, from the VRS's calibration."""
    from projectaria_tools.core import data_provider
    from projectaria_tools.core.stream_id import StreamId

    with capture_native_stderr():
        provider = data_provider.create_vrs_data_provider(str(source))
    calib = provider.get_device_calibration() if provider is not None else None
    if calib is None:
        raise InputError("no device calibration in the VRS: the upright turn is unknown", source)
    device_T_cpf = calib.get_transform_device_cpf().to_matrix()
    turns = {}
    for stream in provider.get_all_streams():
        sid = f"{int(stream.get_type_id())}-{int(stream.get_instance_id())}"
        if not _selected(int(sid.split("-")[0]), slam):
            continue
        camera = calib.get_camera_calib(provider.get_label_from_stream_id(StreamId(sid)))
        if camera is None:
            raise InputError(f"stream {sid}: no camera calibration in the VRS", source)
        device_T_camera = camera.get_transform_device_camera().to_matrix()
        turns[sid] = upright_turn(np.linalg.inv(device_T_camera) @ device_T_cpf)
    return turns


def stream_thresholds(source: Path, slam: bool) -> dict[str, dict[str, float]]:
    """EgoBlur's per-camera thresholds of the selected Aria Gen2 camera streams
    (``{stream id: {class: threshold}}``); empty for a Gen1 recording."""
    from projectaria_tools.core import data_provider
    from projectaria_tools.core.stream_id import StreamId

    with capture_native_stderr():
        provider = data_provider.create_vrs_data_provider(str(source))
    out = {}
    for stream in provider.get_all_streams():
        sid = f"{int(stream.get_type_id())}-{int(stream.get_instance_id())}"
        if _selected(int(sid.split("-")[0]), slam):
            found = camera_thresholds(provider.get_label_from_stream_id(StreamId(sid)))
            if found is not None:
                out[sid] = found
    return out


def _decode(buf, fmt: str) -> np.ndarray:
    if fmt not in DECODABLE:
        raise _Undecodable(f"{fmt} images cannot be decoded here")
    image = cv2.imdecode(np.frombuffer(bytes(buf.bytes), np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise _BadFrame(f"a {fmt} buffer did not decode")
    return image


def _unblurred_record(sid: str, buf, info, why: str) -> dict:
    """The --log line of a frame copied unblurred: it has no boxes, it was not searched."""
    return {
        "stream_id": sid,
        "record_index": int(buf.record_index),
        "timestamp_s": float(info.timestamp),
        "copied_unblurred": why,
    }


def blur_vrs(
    source: Path | str,
    output: Path | str,
    detector,
    cfg: BlurConfig,
    *,
    slam: bool = False,
    copy_undecodable: bool = False,
    progress: bool = True,
    log: Path | str | None = None,
    overwrite: bool = False,
    video: VideoConfig | None = None,
    gen2_thresholds: bool = False,
) -> VrsBlurReport:
    """Write ``output``: ``source`` with faces in its RGB (and SLAM) images blurred; an
    existing ``output`` (or ``log``) is replaced only with ``overwrite``; ``video``: how
    blurred H.265 frames are re-encoded; ``gen2_thresholds``: each Aria Gen2 camera
    stream keeps the detections at or above EgoBlur's threshold for that camera
    (blur/egoblur_gen2.py; the detector runs at the lowest)."""
    import vrsbindings  # the `vrs` package (pyvrs); imported here: only this mode needs it

    cfg.check()
    video = video or VideoConfig()
    video.check()
    source, output = Path(source), Path(output)
    if not source.is_file():
        raise InputError("VRS file not found", source)
    check_file_output(output, overwrite, [source], option="OUTPUT")
    if log is not None:
        check_file_output(Path(log), overwrite, [source], "--log", {"OUTPUT": output})
    if not output.parent.is_dir():
        raise OutputError("output folder does not exist", output.parent)
    report = VrsBlurReport(source, output, detector=detector.describe())
    records: list[dict] = []
    with (
        writing_file(output, overwrite, [source], option="OUTPUT") as partial,
        open_temp(partial) as held,
    ):
        _blur_to(
            source,
            held_name(held, partial),
            output,
            report,
            records,
            detector,
            cfg,
            slam,
            copy_undecodable,
            progress,
            video,
            gen2_thresholds,
            vrsbindings,
        )

    if log is not None:  # a header line (what ran), then one line per selected frame
        header = {
            "source": str(source),
            "output": str(output),
            "detector": report.detector,
            "style": cfg.style.to_dict(),
            "jpeg_quality": cfg.jpeg_quality,
            "slam": slam,
        }
        if any(s.image_format == "video" for s in report.streams.values()):
            header["video"] = video.to_dict()
        with writing_file(Path(log), overwrite, [source], "--log", {"OUTPUT": output}) as tmp:
            with open_temp(tmp, "w", encoding="utf-8") as fh:
                fh.write("".join(json.dumps(r) + "\n" for r in [header, *records]))
    return report


def _blur_to(
    source,
    partial,
    output,
    report,
    records,
    detector,
    cfg,
    slam,
    copy_undecodable,
    progress,
    video,
    gen2_thresholds,
    vrsbindings,
) -> None:
    """Write the blurred copy of ``source`` to ``partial`` (``output``'s temporary file)."""
    filt = open_filter(vrsbindings, source, partial, output)
    try:
        turns = stream_turns(source, slam)
        limits = stream_thresholds(source, slam) if gen2_thresholds else {}
        if limits:
            report.detector["stream_thresholds"] = limits
        _filter(
            filt,
            vrsbindings.ImageBuffer,
            report,
            records,
            detector,
            cfg,
            turns,
            slam,
            copy_undecodable,
            progress,
            video,
            limits,
        )
    except BaseException:  # an error or Ctrl-C: close the partial file with VRS's log held
        with capture_native_stderr():
            filt.abort()
        raise
    with capture_native_stderr():
        status = filt.close()
    if status != 0:
        raise OutputError(f"writing the output VRS failed (code {status})", output)
    check_all_copied(vrsbindings, source, partial, output)


def _filter(
    filt,
    image_buffer,
    report,
    records,
    detector,
    cfg,
    turns,
    slam,
    copy_undecodable,
    progress,
    video_cfg=None,
    limits=None,
) -> None:
    """Feed every image buffer through; blur those of the selected streams in batches."""
    # (buf, stream_id, timestamp, upright image, video state or None) awaiting one
    # detector call; video: (VideoStream, decoded frame, sensor image).
    held: list = []
    videos: dict[str, VideoStream] = {}
    bar = tqdm(
        total=_selected_frames(report.source, slam),
        desc=f"blur-vrs {report.source.name}",
        unit="frame",
        disable=not progress,
    )

    def flush() -> None:
        if not held:
            return
        found = detector.detect([item[3] for item in held])
        if limits:
            found = [
                keep_above(d, limits[item[1]]) if item[1] in limits else d
                for item, d in zip(held, found, strict=True)
            ]
        for (buf, sid, ts, upright, vid), dets in zip(held, found, strict=True):
            stream = report.streams[sid]
            stream.frames += 1
            if vid is not None:
                vs, frame, image = vid
                if len(dets):
                    stream.frames_with_detections += 1
                    stream.boxes += len(dets)
                    blurred = anonymize(upright, dets.boxes, cfg.style)
                    blurred = np.ascontiguousarray(turn_image(blurred, -turns[sid] % 360))
                    changed = blurred != image
                    changed = changed.any(axis=-1) if changed.ndim == 3 else changed
                    data = vs.reencode(frame, blurred, changed)
                elif vs.keep(frame):
                    data = None
                else:  # an inter frame whose reference was re-encoded: re-encode it too
                    data = vs.reencode(frame, image, np.zeros(image.shape[:2], bool))
                if data is None:
                    filt.write(buf)
                else:
                    filt.write(image_buffer(buf.spec, buf.record_index, data))
            elif len(dets):
                stream.frames_with_detections += 1
                stream.boxes += len(dets)
                blurred = turn_image(anonymize(upright, dets.boxes, cfg.style), -turns[sid] % 360)
                blurred = np.ascontiguousarray(blurred)
                ext = DECODABLE[stream.image_format]
                params = [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality] if ext == ".jpg" else []
                ok, enc = cv2.imencode(ext, blurred, params)
                if not ok:
                    raise OutputError(f"cannot re-encode a {ext} frame of stream {sid}")
                filt.write(image_buffer(buf.spec, buf.record_index, enc.tobytes()))
            else:
                filt.write(buf)
            records.append(
                {
                    "stream_id": sid,
                    "record_index": int(buf.record_index),
                    "timestamp_s": ts,
                    "orientation": f"upright ({SHORT_TURNS[turns[sid]]})",
                    "boxes": dets.to_json(),
                }
            )
            bar.update(1)
        held.clear()

    try:
        for buf in filt:
            info = filt.info(buf.record_index)
            sid = info.streamId.get_numeric_name()  # "214-1"
            if not _selected(int(sid.split("-")[0]), slam):
                filt.write(buf)
                continue
            fmt = str(buf.spec.image_format)
            stream = report.streams.setdefault(sid, StreamReport(sid, fmt))
            if stream.action != "blurred":
                stream.frames += 1
                filt.write(buf)
                continue
            vid = None
            try:
                if fmt == "video":
                    if sid not in videos:
                        why = unsupported(str(buf.spec.codec_name))
                        if why is not None:
                            raise _Undecodable(why)
                        codec = str(buf.spec.codec_name)
                        videos[sid] = VideoStream(sid, codec, video_cfg, report.source)
                    frame, image = videos[sid].decode(bytes(buf.bytes))
                    vid = (videos[sid], frame, image)
                else:
                    image = _decode(buf, fmt)
            except _Undecodable as exc:
                if not copy_undecodable:
                    raise InputError(
                        f"stream {sid}: {exc}, so it cannot be blurred; nothing was written "
                        "(--copy-undecodable copies such streams unblurred)",
                        report.source,
                    ) from None
                stream.action = f"copied UNBLURRED ({exc})"
                stream.frames += 1
                filt.write(buf)
                continue
            except _BadFrame as exc:  # this frame only: the next ones are decoded and blurred
                where = f"record #{buf.record_index} at {info.timestamp:.6f} s"
                if not copy_undecodable:
                    raise InputError(
                        f"stream {sid}: {where}: {exc}, so it cannot be blurred; nothing was "
                        "written (--copy-undecodable copies such frames unblurred)",
                        report.source,
                    ) from None
                flush()  # the frames before it first: the log stays in record order
                stream.frames += 1
                stream.unblurred_frames.append(where)
                filt.write(buf)
                records.append(_unblurred_record(sid, buf, info, str(exc)))
                bar.update(1)
                continue
            upright = np.ascontiguousarray(turn_image(image, turns[sid]))
            held.append((buf, sid, float(info.timestamp), upright, vid))
            if len(held) >= cfg.batch_size:
                flush()
        flush()
    finally:
        bar.close()
