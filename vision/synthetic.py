"""Synthetic overhead frames of known garment area, for vision's tests and ``flinglab bench vision``.

A textured table (low-frequency blotches plus fine grain), a garment-shaped polygon (body, sleeves)
in one colour with its own weave texture and a light gradient, an optional shadow band darkening
table and garment alike, and Gaussian sensor noise.  The true garment mask is returned with the
frame, so a test knows the exact pixel area.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SyntheticGarment:
    colour_bgr: tuple[int, int, int] = (40, 40, 190)  # a red: hue near 0, testing the wrap-around
    centre_frac: tuple[float, float] = (0.5, 0.5)
    size_frac: float = 0.35  # body width as a fraction of the frame's height
    spread: float = 1.0  # 1 = laid flat; below 1 the sleeves fold in and the body shrinks
    angle_deg: float = 0.0


def table_texture(height: int, width: int, rng: np.random.Generator,
                  base_bgr: tuple[int, int, int] = (165, 175, 180), blotch: float = 10.0,
                  grain: float = 4.0) -> np.ndarray:
    """A grey-beige table with mild low-frequency blotches and fine grain, BGR uint8."""
    low = rng.normal(0.0, blotch, (max(height // 64, 2), max(width // 64, 2))).astype(np.float32)
    low = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.normal(0.0, grain, (height // 4 + 1, width // 4 + 1)).astype(np.float32),
                      (width, height), interpolation=cv2.INTER_NEAREST)
    img = np.stack([base_bgr[c] + low + fine for c in range(3)], axis=2)
    return np.clip(img, 0, 255, out=img).astype(np.uint8)


def garment_polygon(height: int, width: int, g: SyntheticGarment) -> np.ndarray:
    """A T-shirt-like outline (body and two sleeves), (K, 2) float pixel points."""
    b = g.size_frac * height  # body width
    sl = 0.45 * b * g.spread  # sleeve reach
    pts = np.array([
        (-0.5, -0.6), (-0.2, -0.7), (0.2, -0.7), (0.5, -0.6),  # shoulders and collar
        (0.5 + sl / b, -0.35), (0.5 + sl / b, -0.05), (0.5, -0.15),  # right sleeve
        (0.5, 0.7), (-0.5, 0.7),  # hem
        (-0.5, -0.15), (-0.5 - sl / b, -0.05), (-0.5 - sl / b, -0.35),  # left sleeve
    ]) * b * np.array([1.0, 0.6 + 0.4 * g.spread])
    a = np.deg2rad(g.angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return pts @ rot.T + np.array([g.centre_frac[0] * width, g.centre_frac[1] * height])


def synthetic_frame(height: int, width: int, garment: SyntheticGarment | None, rng: np.random.Generator,
                    shadow: bool = True, noise_std: float = 3.0,
                    table_bgr: tuple[int, int, int] = (165, 175, 180)) -> tuple[np.ndarray, np.ndarray]:
    """(frame BGR uint8, true garment mask bool).  ``garment=None`` gives the empty table."""
    frame = table_texture(height, width, rng, table_bgr).astype(np.float32)
    truth = np.zeros((height, width), np.uint8)
    if garment is not None:
        cv2.fillPoly(truth, [np.round(garment_polygon(height, width, garment) * 16).astype(np.int32)], 255,
                     lineType=cv2.LINE_8, shift=4)
        weave = cv2.resize(rng.normal(0.0, 6.0, (height // 3 + 1, width // 3 + 1)).astype(np.float32),
                           (width, height), interpolation=cv2.INTER_LINEAR)
        ramp = np.linspace(0.85, 1.05, width, dtype=np.float32)[None, :]  # light falls off to one side
        cloth = np.stack([c * ramp + weave for c in garment.colour_bgr], axis=2)
        np.copyto(frame, cloth, where=(truth > 0)[..., None])
    if shadow:  # a soft-edged band, e.g. the arm's shadow across garment and table
        band = np.zeros((height, width), np.float32)
        pts = np.array([(0.15 * width, 0), (0.3 * width, 0), (0.55 * width, height), (0.4 * width, height)])
        cv2.fillPoly(band, [pts.astype(np.int32)], 1.0)
        band = cv2.GaussianBlur(band, (0, 0), max(height / 200, 1.0))
        frame *= (1.0 - 0.35 * band)[..., None]
    if noise_std > 0:
        frame += rng.standard_normal(frame.shape, dtype=np.float32) * np.float32(noise_std)
    return np.clip(frame, 0, 255, out=frame).astype(np.uint8), truth > 0
