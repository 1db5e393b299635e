"""TorchScript glue for EgoBlur Gen2's scripted detectron2 export (imports torch).

That export's ``inference`` returns instances of a TorchScript class defined only inside
the model file; Python cannot hold such an object unless detectron2 has registered the
class (what EgoBlur's ``patch_instances`` does). Wrapping the model in a scripted module
that calls ``get_fields()`` inside TorchScript returns plain tensors instead.
"""

from __future__ import annotations

import torch


class Gen2Fields(torch.nn.Module):
    """``forward(image) -> get_fields()`` of the single image's instances."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        results = self.model.inference([{"image": image}], do_postprocess=False)
        return results[0].get_fields()


def wrap_gen2(model) -> torch.jit.ScriptModule:
    return torch.jit.script(Gen2Fields(model))
