"""The crop classifier: the drone's type from its two ROI crops alone (beyond the paper; MMAUD's class column).

The class cue (:mod:`prinet.models.network`) and the size classifier read the box's size times its depth, which
separates the M30 and M300 from the rest; the Mavic 3 and the Phantom 4 are 11 % apart in size, and what tells
them apart is their shape and shade (a long dark body against a square white shell). A ROI crop is scaled to its
box, so it holds that shape and no size: the two cues are independent, and :mod:`prinet.track.classes` multiplies
their probabilities. Whether the shape shows depends on the pixels the drone spans: measured on held-out flights
(docs/accuracy.md, "Classification"), at MMAUD's resolution (5-20 px) the crops alone are right on about 80 % of
frames and, with the size, on 96 %; at the quick rig's quarter resolution (2 px) they hold little.

Four blocks of ``Conv 3x3 -> BatchNorm -> ReLU -> MaxPool 2x2`` (16, 32, 64, 64 channels) over the left and
right crops stacked (6 channels; black pixels filled as the stereo encoder fills them,
:func:`~prinet.models.encoders.fill_black`), a global mean pool, dropout 0.3 and a linear layer to C logits,
divided by ``temperature`` (the inverse of its weight beside the size, fitted on the validation flights,
:mod:`prinet.train.crop_class`: a crop that adds nothing to the size gives uniform probabilities). Its
``shade`` (:mod:`prinet.models.shade`: the drone's darkest level against its sky, given the sky's colour and the
box's size; fitted and weighed beside it) adds its log-likelihoods to those logits in :meth:`CropClassifier.probs`.

Shapes: left, right (B, 3, H, W) float in [0, 1] -> (B, C) logits / probabilities in the order of ``classes``
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from prinet.models.encoders import fill_black
from prinet.models.shade import ShadeClassifier, shade_cues

CHANNELS = (16, 32, 64, 64)
#: The cues of :meth:`CropClassifier.probs`: the network on the crops, and the shade classifier.
PARTS = ("crops", "shade")


def _check_parts(parts: tuple[str, ...]) -> None:
    if set(parts) - set(PARTS) or not parts:
        raise ValueError(f"CropClassifier.probs: parts must be among {list(PARTS)}, found {list(parts)}")


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.ReLU(), nn.MaxPool2d(2)
    )


class CropClassifier(nn.Module):
    """The drone's class from its stereo crops; ``classes`` the class ids of its outputs, in order."""

    def __init__(self, classes: tuple[int, ...]) -> None:
        super().__init__()
        if len(classes) < 2:
            raise ValueError(f"CropClassifier: expected at least 2 classes, found {list(classes)}")
        self.classes = tuple(int(c) for c in classes)
        widths = (6, *CHANNELS)
        self.features = nn.Sequential(*(_block(i, o) for i, o in zip(widths, widths[1:])))
        self.drop = nn.Dropout(0.3)
        self.fc = nn.Linear(CHANNELS[-1], len(classes))
        self.register_buffer("temperature", torch.ones(()))
        # the drone's shade against its sky (:mod:`prinet.models.shade`), fitted beside the crops
        self.shade: ShadeClassifier | None = None

    def logits(self, left: Tensor, right: Tensor) -> Tensor:
        """The network's own logits (B, C), before the temperature."""
        if left.ndim != 4 or left.shape != right.shape or left.shape[1] != 3:
            raise ValueError(
                f"CropClassifier: expected left and right crops (B, 3, H, W) of one shape, found "
                f"{tuple(left.shape)} and {tuple(right.shape)}"
            )
        x = torch.cat([fill_black(left), fill_black(right)], dim=1)  # (B, 6, H, W)
        x = self.features(x).mean(dim=(2, 3))  # (B, 64)
        return self.fc(self.drop(x))

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        """Logits (B, C), divided by the temperature."""
        return self.logits(left, right) / self.temperature

    def cue_scores(self, left: Tensor, right: Tensor, angle=None) -> dict[str, Tensor]:
        """Each cue's own class scores (B, C) float64, at weight 1, in eval mode and without gradients:
        ``crops``, the network's logits before the temperature, and, where the classifier has a shade classifier
        and the boxes' angular sizes ``angle`` (B,) rad are given, ``shade``, its log-likelihoods, and the cues
        they read, ``shade_cues`` (B, 9) (features then covariates: what a flight's evidence averages,
        :meth:`~prinet.models.shade.ShadeClassifier.log_evidence`)."""
        was = self.training
        self.eval()
        try:
            with torch.inference_mode():
                scores = {"crops": self.logits(left, right).double()}
        finally:
            self.train(was)
        if self.shade is not None and angle is not None:
            features, covariates = shade_cues(left.numpy(), right.numpy(), np.asarray(angle, np.float64))
            scores["shade"] = torch.from_numpy(self.shade.log_likelihood(features, covariates))
            scores["shade_cues"] = torch.from_numpy(np.column_stack([features, covariates]))
        return scores

    def combine(
        self, scores: dict[str, Tensor], parts: tuple[str, ...] = PARTS, weighted: bool = True
    ) -> Tensor:
        """Class probabilities (B, C) of the cues ``parts`` of :meth:`cue_scores`, summed: each at its weight
        beside the size (the crops divided by the temperature, the shade times its ``weight``), or with
        ``weighted`` False each at weight 1, what a cue reads alone (where its weight may be 0)."""
        _check_parts(parts)
        logit = torch.zeros_like(scores["crops"])
        if "crops" in parts:
            logit = logit + (scores["crops"] / self.temperature.double() if weighted else scores["crops"])
        if "shade" in parts and "shade" in scores:
            logit = logit + (self.shade.weight if weighted else 1.0) * scores["shade"]
        return torch.softmax(logit, dim=1)

    def probs(self, left: Tensor, right: Tensor, angle=None, parts: tuple[str, ...] = PARTS) -> Tensor:
        """Class probabilities (B, C), each cue at its weight: :meth:`combine` of :meth:`cue_scores` (``parts``
        picks which of :data:`PARTS` count, both by default)."""
        _check_parts(parts)  # before the network runs
        return self.combine(self.cue_scores(left, right, angle), parts)


__all__ = ["PARTS", "CropClassifier"]
