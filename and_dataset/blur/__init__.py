"""Face and licence-plate blurring: ingested frames, single images and VRS recordings.

Modules, in the order data flows through them: ``detector`` (the interface),
``centerface`` / ``egoblur`` (backends), ``anonymize`` (the blur itself), ``engine``
(batches, worker processes, atomic writes), ``recording`` / ``images`` / ``vrs`` (the
three modes) and ``records`` (the per-frame blur log and the privacy guard's questions).
"""

from and_dataset.blur.records import (
    BlurRecord,
    frame_has_blur_record,
    read_blur_records,
    unblurred_frames,
)

__all__ = ["BlurRecord", "frame_has_blur_record", "read_blur_records", "unblurred_frames"]
