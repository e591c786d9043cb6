"""Person vectors: what the ReID and action heads see for each person in a frame.

Two sources, one per detection path:

- detection-token path (published weights): the token's final hidden vector, as in the
  paper (:func:`people_from_tokens`);
- dense path (our default): :func:`person_vectors`, the patch tokens average-pooled
  inside the box, fused with a colour-histogram descriptor of the whole, upper and
  lower box and the box geometry. Measured on simple figures: 0.94 ReID accuracy for
  histograms against 0.60-0.67 for pooled tokens (DESIGN.md); the geometry carries what
  the action head needs to tell lagging (box shrinking) from following.

Everything is batched over the boxes of a batch of frames and is plain torch
(``grid_sample`` does the RoI sampling), so training and inference share it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from escort_robot.perception.box_ops import cxcywh_to_xyxy, xyxy_to_cxcywh
from escort_robot.perception.yolos import YolosOutput

GEOMETRY_SIZE = 4  # (cx, cy, w, h) of the box, normalised
EGO_SIZE = 1  # the robot's forward speed (m/s, from odometry) when the frame was taken


@dataclass(frozen=True)
class PersonFeatureSpec:
    use_tokens: bool = True  # box-pooled patch tokens
    use_colour: bool = True  # colour histograms of the whole / upper / lower box
    use_geometry: bool = True  # the box itself
    use_ego: bool = False  # the robot's own speed (action head: moving away vs. left behind)
    token_samples_hw: tuple[int, int] = (8, 4)  # bilinear samples per box on the token grid
    colour_samples_hw: tuple[int, int] = (32, 16)  # samples per box on the image
    colour_bins: int = 4  # per channel; the joint RGB histogram has bins**3 cells
    token_weight: float = 1.0  # scale of the unit-norm token part in the fused vector
    colour_weight: float = 1.0  # scale of the unit-norm colour part

    def __post_init__(self) -> None:
        if not (self.use_tokens or self.use_colour or self.use_geometry):
            raise ValueError("PersonFeatureSpec: at least one of tokens/colour/geometry needed")
        if not isinstance(self.use_ego, bool):
            raise ValueError(f"PersonFeatureSpec.use_ego = {self.use_ego!r}: must be a bool")
        if self.colour_bins < 1:
            raise ValueError(f"PersonFeatureSpec.colour_bins = {self.colour_bins}: must be >= 1")
        for name in ("token_samples_hw", "colour_samples_hw"):
            sh, sw = getattr(self, name)
            if sh < 1 or sw < 1:
                raise ValueError(f"PersonFeatureSpec.{name} = {(sh, sw)}: both must be >= 1")
        if self.colour_samples_hw[0] < 2:
            raise ValueError("PersonFeatureSpec.colour_samples_hw: need >= 2 rows (upper/lower)")

    def colour_size(self) -> int:
        return 3 * self.colour_bins**3

    def vector_size(self, hidden_size: int) -> int:
        """d_person for a backbone of width ``hidden_size``."""
        return (
            (hidden_size if self.use_tokens else 0)
            + (self.colour_size() if self.use_colour else 0)
            + (GEOMETRY_SIZE if self.use_geometry else 0)
            + (EGO_SIZE if self.use_ego else 0)
        )


def box_sampling_grid(boxes_xyxy: torch.Tensor, samples_hw: tuple[int, int]) -> torch.Tensor:
    """[N, 4] boxes in [0, 1] -> [N, sh, sw, 2] grid_sample coordinates (align_corners=False).

    Samples sit at the centres of an sh x sw partition of each box, so their mean is the
    box's RoI-Align average.
    """
    sh, sw = samples_hw
    dev, dt = boxes_xyxy.device, boxes_xyxy.dtype
    fy = (torch.arange(sh, device=dev, dtype=dt) + 0.5) / sh  # [sh]
    fx = (torch.arange(sw, device=dev, dtype=dt) + 0.5) / sw
    x1, y1, x2, y2 = (boxes_xyxy[:, i, None] for i in range(4))
    ys = y1 + fy[None] * (y2 - y1)  # [N, sh]
    xs = x1 + fx[None] * (x2 - x1)  # [N, sw]
    grid = torch.stack(
        (xs[:, None, :].expand(-1, sh, -1), ys[:, :, None].expand(-1, -1, sw)), dim=-1
    )
    return grid * 2 - 1  # [0, 1] -> [-1, 1]


def sample_boxes(
    maps: torch.Tensor,
    boxes_xyxy: torch.Tensor,
    batch_index: torch.Tensor,
    samples_hw: tuple[int, int],
) -> torch.Tensor:
    """Bilinear samples of maps [B, C, H, W] inside each box -> [N, C, sh, sw].

    With one map (the robot's case: every box from the same frame) the boxes' grids are
    stacked into one tall grid on that map, rather than copying the map once per box.
    """
    grid = box_sampling_grid(boxes_xyxy.to(maps.dtype), samples_hw)
    if maps.shape[0] == 1 and not bool((batch_index != 0).any()):
        n, (sh, sw), c = grid.shape[0], samples_hw, maps.shape[1]
        tall = F.grid_sample(
            maps,
            grid.reshape(1, n * sh, sw, 2),
            mode="bilinear",
            padding_mode="border",
            align_corners=False,
        )  # [1, C, N*sh, sw]
        return tall.reshape(c, n, sh, sw).transpose(0, 1)
    return F.grid_sample(
        maps[batch_index], grid, mode="bilinear", padding_mode="border", align_corners=False
    )


def pool_box_tokens(
    out: YolosOutput,
    boxes_xyxy: torch.Tensor,
    batch_index: torch.Tensor,
    samples_hw: tuple[int, int] = (8, 4),
) -> torch.Tensor:
    """RoI average of the patch tokens inside each box: [N, d]. Differentiable in the tokens."""
    grid = out.patch_tokens.permute(0, 3, 1, 2)  # [B, d, h, w]
    gh, gw = grid.shape[-2:]
    h_px, w_px = out.input_size_hw
    # The token grid covers gh*p x gw*p pixels: the remainder of H, W is cut off.
    cover = boxes_xyxy.new_tensor([w_px / (gw * out.patch_size), h_px / (gh * out.patch_size)] * 2)
    return sample_boxes(grid, boxes_xyxy * cover, batch_index, samples_hw).mean((-2, -1))


def soft_bin_weights(values: torch.Tensor, bins: int) -> torch.Tensor:
    """[...] in [0, 1] -> [..., bins] linear-interpolation weights summing to 1."""
    pos = (values.clamp(0, 1) * bins - 0.5).clamp(0, bins - 1)  # position among bin centres
    centres = torch.arange(bins, device=values.device, dtype=values.dtype)
    return (1 - (pos[..., None] - centres).abs()).clamp(min=0)


def colour_descriptor(
    images_rgb01: torch.Tensor,
    boxes_xyxy: torch.Tensor,
    batch_index: torch.Tensor,
    samples_hw: tuple[int, int] = (32, 16),
    bins: int = 4,
) -> torch.Tensor:
    """Joint RGB histograms of the whole, upper and lower half of each box: [N, 3*bins^3].

    Each histogram is L1-normalised then square-rooted (Hellinger), so it has unit L2
    norm and L2 distances between descriptors are meaningful; the three are
    concatenated and divided by sqrt(3): the descriptor has unit norm.
    """
    with torch.no_grad():  # an input feature: nothing upstream to train
        px = sample_boxes(images_rgb01.float(), boxes_xyxy.float(), batch_index, samples_hw)
        w = soft_bin_weights(px, bins)  # [N, 3, sh, sw, bins]
        n, half = w.shape[0], samples_hw[0] // 2
        counts = []  # soft counts [N, bins^3] of the upper and the lower half
        for rows in (slice(0, half), slice(half, None)):
            r, g, b = (w[:, c, rows].flatten(1, 2) for c in range(3))  # [N, P, bins]
            rg = (r[..., :, None] * g[..., None, :]).reshape(n, r.shape[1], bins * bins)
            counts.append(torch.bmm(rg.transpose(1, 2), b).flatten(1))  # [N, i*j*k]
        upper, lower = counts
        rows_px = samples_hw[1]
        sizes = (samples_hw[0] * rows_px, half * rows_px, (samples_hw[0] - half) * rows_px)
        parts = [
            (hist / size).clamp(min=0).sqrt()
            for hist, size in zip((upper + lower, upper, lower), sizes, strict=True)
        ]
        return torch.cat(parts, dim=1) / 3**0.5


def person_vectors(
    out: YolosOutput,
    boxes_xyxy: torch.Tensor,
    batch_index: torch.Tensor | None = None,
    images_rgb01: torch.Tensor | None = None,
    spec: PersonFeatureSpec | None = None,
    ego_speed_mps: torch.Tensor | None = None,
) -> torch.Tensor:
    """The dense path's person vectors [N, d_person] for boxes [N, 4] (xyxy, normalised).

    ``batch_index`` [N] says which frame of the batch each box is in (default: all in
    frame 0). ``images_rgb01`` [B, 3, H', W'] are the frames in [0, 1] RGB, at any size
    (boxes are normalised); needed when the spec uses colour. ``ego_speed_mps`` [B]: the
    robot's forward speed per frame; needed when the spec uses ego.
    Layout: [tokens / |tokens| * token_weight, colour * colour_weight, cx, cy, w, h, ego].
    """
    spec = spec or PersonFeatureSpec()
    if boxes_xyxy.ndim != 2 or boxes_xyxy.shape[-1] != 4:
        raise ValueError(f"boxes_xyxy must be [N, 4], got {list(boxes_xyxy.shape)}")
    boxes = boxes_xyxy.to(out.patch_tokens.device).float().clamp(0.0, 1.0)
    if batch_index is None:
        batch_index = torch.zeros(boxes.shape[0], dtype=torch.long, device=boxes.device)
    batch_index = batch_index.to(device=boxes.device, dtype=torch.long)
    parts = []
    if spec.use_tokens:
        tokens = pool_box_tokens(out, boxes, batch_index, spec.token_samples_hw).float()
        parts.append(F.normalize(tokens, dim=-1) * spec.token_weight)
    if spec.use_colour:
        if images_rgb01 is None:
            raise ValueError("person_vectors: the spec uses colour, so images_rgb01 is needed")
        colour = colour_descriptor(
            images_rgb01.to(boxes.device),
            boxes,
            batch_index,
            spec.colour_samples_hw,
            spec.colour_bins,
        )
        parts.append(colour * spec.colour_weight)
    if spec.use_geometry:
        parts.append(xyxy_to_cxcywh(boxes))
    if spec.use_ego:
        if ego_speed_mps is None:
            raise ValueError("person_vectors: the spec uses ego, so ego_speed_mps is needed")
        ego = torch.as_tensor(ego_speed_mps, dtype=torch.float32, device=boxes.device)
        if not bool(torch.isfinite(ego).all()):
            raise ValueError(f"person_vectors: ego_speed_mps must be finite, got {ego.tolist()}")
        parts.append(ego.reshape(-1)[batch_index][:, None])
    return torch.cat(parts, dim=-1)


@dataclass
class TokenPeople:
    """The detection tokens of one image classified as persons (the paper's path)."""

    token_index: torch.Tensor  # [N] long, into the D detection tokens
    boxes_xyxy: torch.Tensor  # [N, 4] normalised to the input size
    scores: torch.Tensor  # [N] person probability
    vectors: torch.Tensor  # [N, d] the tokens' final hidden vectors: the person vectors


def people_from_tokens(out: YolosOutput, image_index: int, min_score: float = 0.5) -> TokenPeople:
    """Tokens whose most probable real class is person, with probability >= min_score.

    The rule of Hugging Face's post-processing: the no-object class is left out of the
    arg-max, then the winner's probability is thresholded.
    """
    prob = out.logits[image_index].softmax(-1)[:, :-1]  # [D, C]
    best = prob.argmax(-1)
    score = prob[:, out.person_class_index]
    keep = torch.nonzero((best == out.person_class_index) & (score >= min_score)).flatten()
    return TokenPeople(
        token_index=keep,
        boxes_xyxy=cxcywh_to_xyxy(out.pred_boxes[image_index, keep]),
        scores=score[keep],
        vectors=out.det_tokens[image_index, keep],
    )
