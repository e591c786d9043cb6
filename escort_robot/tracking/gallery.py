"""The escortee's appearance gallery: the enrolment reference and recent confident views.

The associator (associator.py) measures each person's ReID embedding against it: the
paper's distance to the reference (the mean of the enrolment embeddings), and the
distance to the nearest of the reference and the recent views, which re-finds an
escortee whose look has drifted from the enrolment (light, pose, range).
"""

from __future__ import annotations

from collections import deque

import torch


class AppearanceGallery:
    """The reference (mean of the enrolment embeddings) and recent confident embeddings."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._enrolled: list[torch.Tensor] = []
        self._recent: deque[torch.Tensor] = deque(maxlen=size)
        self.additions = 0

    @property
    def enrolled(self) -> bool:
        return bool(self._enrolled)

    @property
    def reference(self) -> torch.Tensor:
        if not self._enrolled:
            raise RuntimeError("no reference enrolled")
        return torch.stack(self._enrolled).mean(0)

    def __len__(self) -> int:
        return len(self._recent)

    def enrol(self, embedding: torch.Tensor) -> None:
        self._enrolled.append(embedding.detach().float())

    def add(self, embedding: torch.Tensor) -> None:
        self._recent.append(embedding.detach().float())
        self.additions += 1

    def clear(self, keep_reference: bool = False) -> None:
        if not keep_reference:
            self._enrolled.clear()
        self._recent.clear()
        self.additions = 0

    def reference_distances(self, embeddings: torch.Tensor) -> torch.Tensor:
        """[N, e] -> [N]: the paper's distance, to the reference."""
        return (embeddings.float() - self.reference).norm(dim=-1)

    def gallery_distances(self, embeddings: torch.Tensor) -> torch.Tensor:
        """[N, e] -> [N]: the distance to the nearest of reference and recent embeddings."""
        gallery = torch.stack([self.reference, *self._recent])  # [G, e]
        return torch.cdist(embeddings.float(), gallery).min(dim=1).values
