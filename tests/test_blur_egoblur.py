"""The EgoBlur backend on TorchScript stand-ins with EgoBlur's input/output contracts.

The real EgoBlur Gen1/Gen2 weights cannot be downloaded here (they sit behind a licence
form on projectaria.com), so these tests script small modules with the same contracts:
a (3, H, W) uint8 BGR tensor in; ``(boxes, labels, scores, dims)`` out (Gen1), or a
detectron2-style ``inference([{"image": t}], do_postprocess=False)`` returning instances
with ``get_fields()`` (Gen2). The stand-ins "detect" pure-colour marker rectangles, so
the expected boxes are known exactly and a BGR/RGB mix-up would be caught.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip(
    "torch", reason="torch is not installed (pip install torch==2.13.0; the dev extra has it)"
)

from and_dataset.blur.detector import FACE, LICENSE_PLATE  # noqa: E402
from and_dataset.blur.egoblur import EgoBlurSpec  # noqa: E402
from and_dataset.core.errors import InputError  # noqa: E402

BLUE, GREEN = (255, 0, 0), (0, 255, 0)  # BGR


def marker_box(image: torch.Tensor, channel: int) -> torch.Tensor:
    """x1, y1, x2, y2 of the pixels that are 255 in ``channel`` and 0 in the others."""
    hit = image[channel] == 255
    for c in range(3):
        if c != channel:
            hit = hit & (image[c] == 0)
    yx = torch.nonzero(hit)  # K, 2
    if yx.shape[0] == 0:
        return torch.zeros((0, 4))
    ys, xs = yx[:, 0], yx[:, 1]
    return torch.stack([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]).float().unsqueeze(0)


class Gen1StandIn(torch.nn.Module):
    """forward(image) -> (boxes, labels, scores, dims), like EgoBlur Gen1's TorchScript."""

    def __init__(self, channel: int):
        super().__init__()
        self.channel = channel

    def forward(self, image: torch.Tensor):
        box = marker_box(image, self.channel)
        # the marker, a near-duplicate (NMS must drop it) and a weak box (threshold drops it)
        boxes = torch.cat([box, box + 2.0, torch.tensor([[0.0, 0.0, 10.0, 10.0]])])
        scores = torch.tensor([0.95, 0.93, 0.5])[-boxes.shape[0] :]
        labels = torch.zeros(boxes.shape[0], dtype=torch.int64)
        dims = torch.tensor([image.shape[1], image.shape[2]])
        return boxes, labels, scores, dims


@torch.jit.script
class StandInInstances:
    """The fields EgoBlur's scripted detectron2 Instances expose through get_fields()."""

    def __init__(self, boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor):
        self.boxes = boxes
        self.scores = scores
        self.classes = classes

    def get_fields(self) -> dict[str, torch.Tensor]:
        return {"pred_boxes": self.boxes, "scores": self.scores, "pred_classes": self.classes}


class Gen2StandIn(torch.nn.Module):
    """inference([{"image": t}], do_postprocess) -> instances, like the Gen2 export."""

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return image

    @torch.jit.export
    def inference(self, batched_inputs: list[dict[str, torch.Tensor]], do_postprocess: bool):
        out: list[StandInInstances] = []
        for item in batched_inputs:
            image = item["image"]
            face, plate = marker_box(image, 0), marker_box(image, 1)
            boxes = torch.cat([face, plate])
            scores = torch.full((boxes.shape[0],), 0.8)
            classes = torch.cat([torch.zeros(face.shape[0]), torch.ones(plate.shape[0])]).long()
            out.append(StandInInstances(boxes, scores, classes))
        return out


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("egoblur")
    paths = {
        "face1": root / "face_gen1.jit",
        "lp1": root / "lp_gen1.jit",
        "gen2": root / "face_gen2.pt",
    }
    torch.jit.save(torch.jit.script(Gen1StandIn(0)), str(paths["face1"]))
    torch.jit.save(torch.jit.script(Gen1StandIn(1)), str(paths["lp1"]))
    torch.jit.save(torch.jit.script(Gen2StandIn()), str(paths["gen2"]))
    return paths


def image_with_markers(width: int = 640, height: int = 480) -> np.ndarray:
    image = np.full((height, width, 3), 90, np.uint8)
    yy, xx = np.mgrid[100:180, 200:260]
    image[100:180, 200:260] = np.where((((yy // 4 + xx // 4) % 2) == 0)[..., None], BLUE, 0)
    # a blue-and-black checkerboard "face" (its pure-blue pixels span 200..260 x 100..180)
    image[300:330, 400:500] = GREEN  # "licence plate"
    return image


def test_gen1_face_and_plate_models(models):
    detector = EgoBlurSpec(face_model=models["face1"], lp_model=models["lp1"]).build()
    (dets,) = detector.detect([image_with_markers()])
    assert dets.labels == (FACE, LICENSE_PLATE)
    np.testing.assert_allclose(dets.boxes, [[200, 100, 260, 180], [400, 300, 500, 330]])
    np.testing.assert_allclose(dets.scores, [0.95, 0.95])
    info = detector.describe()
    assert info["thresholds"] == {FACE: 0.9, LICENSE_PLATE: 0.9, "nms_iou": 0.3}
    digest = hashlib.sha256(models["face1"].read_bytes()).hexdigest()
    assert info["models"][FACE]["sha256"] == digest
    # a lower threshold lets the weak box through; grey input works too
    loose = EgoBlurSpec(face_model=models["face1"], face_threshold=0.4).build()
    grey = cv2.cvtColor(image_with_markers(), cv2.COLOR_BGR2GRAY)
    assert len(loose.detect([image_with_markers()])[0]) == 2
    assert len(loose.detect([grey])[0]) == 1  # no pure blue in grey: only the weak box


def test_gen2_scripted_model_resized_and_mapped_back(models):
    detector = EgoBlurSpec(face_model=models["gen2"], generation=2).build()
    assert detector.describe()["working_size"] == 1200
    (dets,) = detector.detect([image_with_markers()])  # the model sees 1200 x 900
    assert dets.labels == (FACE,)  # the plate (class 1) is not this model's class
    np.testing.assert_allclose(dets.boxes, [[200, 100, 260, 180]], atol=2.0)


def test_egoblur_blurs_through_the_cli_in_a_fresh_process(models, tmp_path):
    """A fresh interpreter loads the scripted instances class from the model file alone."""
    src, out = tmp_path / "in.png", tmp_path / "out.png"
    cv2.imwrite(str(src), image_with_markers())
    cmd = [
        sys.executable,
        "-c",
        "from and_cli.build import main; main()",
        "blur",
        "--image",
        str(src),
        "--out",
        str(out),
        "--backend",
        "egoblur",
        "--egoblur-gen",
        "2",
        "--face-model",
        str(models["gen2"]),
        "--shape",
        "box",
        "--box-scale",
        "1",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "1 boxes" in done.stdout
    result = cv2.imread(str(out))
    face = result[100:180, 200:260]
    assert not (face == BLUE).all(axis=2).any()  # the checkerboard is blurred away
    assert face[..., 0].std() < 0.1 * image_with_markers()[100:180, 200:260, 0].std()
    assert np.array_equal(result[300:330, 400:500], image_with_markers()[300:330, 400:500])


def test_bad_egoblur_inputs(models, tmp_path):
    (tmp_path / "junk.jit").write_bytes(b"not torchscript")
    with pytest.raises(InputError, match="not a TorchScript model"):
        EgoBlurSpec(face_model=tmp_path / "junk.jit").build()
    with pytest.raises(InputError, match="not found"):
        EgoBlurSpec(face_model=tmp_path / "missing.jit").build()
    with pytest.raises(InputError, match="generation"):
        EgoBlurSpec(face_model=models["face1"], generation=3).build()
    torch.jit.save(torch.jit.script(torch.nn.Identity()), str(tmp_path / "identity.pt"))
    with pytest.raises(InputError, match=r"not \(boxes, labels, scores, dims\)"):
        EgoBlurSpec(face_model=tmp_path / "identity.pt").build().detect([image_with_markers()])


# A TorchScript file calling torchvision's operators, as EgoBlur's scripted Faster R-CNN
# does. torchvision cannot be installed against this torch build, so the file is scripted
# in a child process that registers stand-in schemas for torchvision::nms and roi_align
# (creation only); this process never registers them, as for a user without a working
# torchvision, so loading it fails as it would fail for that user.
_SCRIPT_TORCHVISION_MODEL = """
import sys, torch
lib = torch.library.Library("torchvision", "DEF")
lib.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
lib.define("roi_align(Tensor input, Tensor rois, float spatial_scale, SymInt pooled_height, "
           "SymInt pooled_width, int sampling_ratio, bool aligned) -> Tensor")

class Pool(torch.nn.Module):
    def forward(self, x: torch.Tensor, rois: torch.Tensor):
        return torch.ops.torchvision.roi_align(x, rois, 1.0, 7, 7, 2, False)

class Detector(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.pool = Pool()

    def forward(self, image: torch.Tensor):
        boxes = torch.zeros(1, 4)
        scores = torch.ones(1)
        self.pool(image.float()[None], torch.zeros(1, 5))
        keep = torch.ops.torchvision.nms(boxes, scores, 0.5)
        return boxes[keep], keep, scores[keep], torch.tensor(image.shape)

torch.jit.save(torch.jit.script(Detector()), sys.argv[1])
"""


def test_scripted_torchvision_model_names_the_missing_operators(tmp_path):
    path, script = tmp_path / "faster_rcnn_like.jit", tmp_path / "make_model.py"
    script.write_text(_SCRIPT_TORCHVISION_MODEL)  # torch.jit.script reads the source file
    subprocess.run([sys.executable, str(script), str(path)], check=True)
    assert not torch._C._jit_get_schemas_for_operator("torchvision::nms")  # not here
    with pytest.raises(InputError) as info:
        EgoBlurSpec(face_model=path).build()
    message = str(info.value)
    assert "torchvision::nms, torchvision::roi_align" in message, message
    assert f"install the torchvision built for torch {torch.__version__}" in message
    assert "not a TorchScript model" not in message and "\n" not in message
