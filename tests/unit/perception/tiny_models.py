"""Tiny random-weight torch nets with the four model contracts' exact signatures, and export.

Where a test needs to know what a net computes, the net is deterministic by
construction (no learned weight decides the asserted value):

* ``TinySegmenterDecoder``: mask 1 is +1 inside the prompt box (corners with
  labels 2 and 3, mapped back to original pixels through ``orig_im_size``),
  -1 outside, with IoU 0.8; mask 0 is its negative with IoU 0.2.
* ``TinyStereo``: disparity = the left image's first input channel; a
  stride-32 branch makes a non-multiple-of-32 input fail at run time.
* ``TinyDetector`` / ``TinyReid``: random weights; tests check shapes only.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812


class TinyDetector(nn.Module):
    """Grounding-DINO signature: ``(pixel_values, input_ids, attention_mask[, token_type_ids])``
    -> ``logits [1, Q, T]``, ``pred_boxes [1, Q, 4]`` (sigmoid, normalized cx, cy, w, h)."""

    def __init__(self, queries: int = 5, vocab: int = 64, dim: int = 8) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, dim, 3, stride=4)
        self.embed = nn.Embedding(vocab, dim)
        self.queries = nn.Parameter(torch.randn(queries, dim))
        self.box = nn.Linear(dim, 4)

    def forward(self, pixel_values: torch.Tensor, input_ids: torch.Tensor,
                attention_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        image = self.conv(pixel_values).mean(dim=(2, 3))
        text = self.embed(input_ids) * attention_mask.unsqueeze(-1).to(torch.float32)
        q = self.queries.unsqueeze(0) + image.unsqueeze(1)
        return 4.0 * torch.einsum("bqd,btd->bqt", q, text), torch.sigmoid(self.box(q)) * 0.5


class TinyDetectorTokenTypes(TinyDetector):
    """:class:`TinyDetector` that also takes HF's ``token_type_ids``."""

    def forward(self, pixel_values: torch.Tensor, input_ids: torch.Tensor,  # type: ignore[override]
                attention_mask: torch.Tensor, token_type_ids: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        logits, boxes = super().forward(pixel_values, input_ids + token_type_ids, attention_mask)
        return logits, boxes


class TinySamEncoder(nn.Module):
    """``image [1, 3, 1024, 1024]`` -> ``image_embeddings [1, 256, 64, 64]``."""

    def __init__(self) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, 256, 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.proj(F.avg_pool2d(image, 16))


class TinySamDecoder(nn.Module):
    """SAM's ONNX decoder signature -> ``masks [1, 2, H, W]``, ``iou_predictions [1, 2]``."""

    def forward(self, image_embeddings: torch.Tensor, point_coords: torch.Tensor,
                point_labels: torch.Tensor, mask_input: torch.Tensor,
                has_mask_input: torch.Tensor, orig_im_size: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = orig_im_size[0], orig_im_size[1]
        scale = 1024.0 / torch.maximum(h, w)
        tl = (point_coords[0] * (point_labels[0] == 2).unsqueeze(-1)).sum(0) / scale
        br = (point_coords[0] * (point_labels[0] == 3).unsqueeze(-1)).sum(0) / scale
        ys = torch.arange(h.to(torch.int64)).to(torch.float32).unsqueeze(1)
        xs = torch.arange(w.to(torch.int64)).to(torch.float32).unsqueeze(0)
        inside = (xs >= tl[0]) & (xs < br[0]) & (ys >= tl[1]) & (ys < br[1])
        # the unused inputs take part (times 0) so the export keeps them as graph inputs
        unused = 0.0 * (image_embeddings.mean() + mask_input.mean() + has_mask_input.sum())
        mask = inside.to(torch.float32) * 2.0 - 1.0 + unused
        masks = torch.stack([-mask, mask]).unsqueeze(0)
        iou = torch.tensor([[0.2, 0.8]]) + unused
        return masks, iou


class TinyStereo(nn.Module):
    """``left, right [1, 3, H, W]`` -> ``disparity [1, 1, H, W]`` (``[1, H, W]`` with
    ``rank3``) equal to ``left[:, 0]``."""

    def __init__(self, rank3: bool = False) -> None:
        super().__init__()
        self.rank3 = rank3
        self.coarse = nn.Conv2d(6, 1, 32, stride=32)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        coarse = F.interpolate(self.coarse(torch.cat([left, right], 1)), scale_factor=32.0)
        disp = left[:, 0:1] + 0.0 * coarse  # shapes clash unless H, W are multiples of 32
        return disp[:, 0] if self.rank3 else disp


class TinyReid(nn.Module):
    """``images [N, 3, 256, 128]`` -> ``features [N, dim]``."""

    def __init__(self, dim: int = 16) -> None:
        super().__init__()
        self.fc = nn.Linear(3 * 4 * 2, dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fc(F.adaptive_avg_pool2d(images, (4, 2)).flatten(1))


class WrongReid(nn.Module):
    """Off-contract re-ID: input named ``input`` and rank 3."""

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        return input.mean(dim=2)


def export_onnx(module: nn.Module, path: Path, args: tuple[torch.Tensor, ...],
                inputs: list[str], outputs: list[str],
                dynamic: dict[str, dict[int, str]] | None = None) -> Path:
    """``torch.onnx.export`` (TorchScript-based: fast, no onnxscript pass) into ``path``."""
    with warnings.catch_warnings():  # deprecation notice of the legacy exporter, tracer notes
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, str(path), input_names=inputs,
                          output_names=outputs, dynamic_axes=dynamic or {}, dynamo=False)
    return path


def export_detector(path: Path, token_types: bool = False) -> Path:
    """A :class:`TinyDetector` ONNX with dynamic H, W and T (Q = 5)."""
    torch.manual_seed(0)
    t = torch.ones(1, 7, dtype=torch.int64)
    names = ["pixel_values", "input_ids", "attention_mask"]
    args: tuple[torch.Tensor, ...] = (torch.randn(1, 3, 32, 48), t, t)
    net: nn.Module = TinyDetector()
    if token_types:
        names.append("token_type_ids")
        args = (*args, torch.zeros_like(t))
        net = TinyDetectorTokenTypes()
    dyn = {"pixel_values": {2: "H", 3: "W"}, **{n: {1: "T"} for n in names[1:]},
           "logits": {2: "T"}}
    return export_onnx(net, path, args, names, ["logits", "pred_boxes"], dyn)


def export_sam(encoder_path: Path, decoder_path: Path) -> tuple[Path, Path]:
    """:class:`TinySamEncoder` and :class:`TinySamDecoder` ONNX (N points, H, W dynamic)."""
    export_onnx(TinySamEncoder(), encoder_path, (torch.zeros(1, 3, 1024, 1024),), ["image"],
                ["image_embeddings"])
    args = (torch.zeros(1, 256, 64, 64), torch.tensor([[[10.0, 10.0], [50.0, 40.0]]]),
            torch.tensor([[2.0, 3.0]]), torch.zeros(1, 1, 256, 256), torch.zeros(1),
            torch.tensor([60.0, 80.0]))
    names = ["image_embeddings", "point_coords", "point_labels", "mask_input",
             "has_mask_input", "orig_im_size"]
    export_onnx(TinySamDecoder(), decoder_path, args, names, ["masks", "iou_predictions"],
                {"point_coords": {1: "N"}, "point_labels": {1: "N"},
                 "masks": {2: "H", 3: "W"}})
    return encoder_path, decoder_path


def export_stereo(path: Path, rank3: bool = False) -> Path:
    """A :class:`TinyStereo` ONNX with dynamic H, W."""
    torch.manual_seed(0)
    x = torch.zeros(1, 3, 64, 96)
    out = {2: "H", 3: "W"} if not rank3 else {1: "H", 2: "W"}
    return export_onnx(TinyStereo(rank3), path, (x, x), ["left", "right"], ["disparity"],
                       {"left": {2: "H", 3: "W"}, "right": {2: "H", 3: "W"}, "disparity": out})


def export_reid(path: Path, dim: int = 16, batch: int | None = None,
                crop_hw: tuple[int, int] = (256, 128)) -> Path:
    """A :class:`TinyReid` ONNX (seed 0: same weights every call); dynamic batch unless
    ``batch`` is given; ``crop_hw`` other than 256x128 makes it off-contract."""
    torch.manual_seed(0)
    dyn = {} if batch else {"images": {0: "N"}, "features": {0: "N"}}
    return export_onnx(TinyReid(dim), path, (torch.zeros(batch or 2, 3, *crop_hw),), ["images"],
                       ["features"], dyn)


def export_wrong_reid(path: Path) -> Path:
    """:class:`WrongReid` as ONNX: input ``input [N, 3, 256]``."""
    return export_onnx(WrongReid(), path, (torch.zeros(2, 3, 256),), ["input"], ["features"],
                       {"input": {0: "N"}})
