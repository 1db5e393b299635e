"""Stage 5, loading: an AND dataset's clips as model-ready samples (map-style
``ClipDataset``, streaming ``IterableClips``, both configured by ``SampleConfig``), with a
cache of decoded frames, the epoch plan that keeps neighbouring clips together, and
``ClipLoader``, a DataLoader whose workers reuse their shared batch buffers."""

from and_dataset.loader.config import SampleConfig
from and_dataset.loader.datasets import ClipDataset, IterableClips
from and_dataset.loader.frame_cache import IMAGENET_MEAN, IMAGENET_STD, FrameCache, decode_resized
from and_dataset.loader.reuse import ClipLoader
from and_dataset.loader.samples import ClipIndex, make_sample

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "ClipDataset",
    "ClipIndex",
    "ClipLoader",
    "FrameCache",
    "IterableClips",
    "SampleConfig",
    "decode_resized",
    "make_sample",
]
