"""TravelUAV-style instructions, seeded (every choice comes from the generator passed in).

The first template is TravelUAV's own; the others vary the wording and what they mention:
the target's relative direction and yaw angle from the start pose (front = x axis, right =
y axis, so the angle is positive clockwise), its attribute description (size, colour,
category) and, when one stands within 250 m, a nearby landmark.
"""

from __future__ import annotations

import numpy as np

SECTORS = ("front", "front right", "right", "rear right", "rear", "rear left", "left", "front left")
LANDMARK_NEAR_M = 250.0

_TEMPLATES = (
    "There is a target in the {orient} of uav. Using your front as the x-axis and your right "
    "as the y-axis, The target is at a yaw angle of {yaw} degrees from you. {desc}{lm} Please "
    "control the drone and find the target.",
    "The target is to your {orient}, at a yaw angle of {yaw} degrees (your front is 0 and "
    "your right is positive). {desc}{lm} Fly there and find it.",
    "Find the {size} {color} {category}. It lies {orient_phrase}, {yaw} degrees from your "
    "heading, about {dist} metres away.{lm}",
    "Turn {turn} degrees and head {orient_dir}. {desc}{lm} Stop when you reach the target.",
    "Your target: {article} {color} {category} of {size} size, {orient_phrase}.{lm} Using your "
    "front as the x-axis and your right as the y-axis, it is at a yaw angle of {yaw} degrees.",
)
_DESC = (
    "The target is {article} {size} {color} {category}.",
    "It is {article} {color} {category}, {size} in size.",
    "Look for {article} {size} {color} {category}.",
)
_LANDMARK = (
    " It is near the {lm}.",
    " It is about {lm_dist} metres from the {lm}.",
    " The {lm} stands close to it.",
)


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def relative_yaw_deg(start_xy: np.ndarray, start_yaw: float, target_xy: np.ndarray) -> float:
    """Target bearing from the start heading, degrees, positive to the right (clockwise)."""
    d = np.asarray(target_xy, float) - np.asarray(start_xy, float)
    ang = np.arctan2(d[1], d[0]) - start_yaw
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    return float(-np.degrees(ang))


def sector(yaw_right_deg: float) -> str:
    """One of 8 direction words for a clockwise angle from the front."""
    k = int(np.floor(((yaw_right_deg % 360.0) + 22.5) / 45.0)) % 8
    return SECTORS[k]


def make_instruction(
    rng: np.random.Generator,
    start_xy: np.ndarray,
    start_yaw: float,
    target_xy: np.ndarray,
    category: str,
    color: str,
    size: str,
    landmarks: list[dict],
) -> tuple[str, int]:
    """An instruction and the template index used."""
    yaw = relative_yaw_deg(start_xy, start_yaw, target_xy)
    orient = sector(yaw)
    words = {
        "orient": orient,
        "orient_phrase": "straight ahead" if orient == "front" else f"to your {orient}",
        "orient_dir": "forward" if orient == "front" else f"to the {orient}",
        "yaw": f"{yaw:.0f}" if rng.random() < 0.5 else f"{yaw:.1f}",
        "turn": f"{'right' if yaw >= 0 else 'left'} about {abs(yaw):.0f}",
        "dist": f"{10 * round(float(np.linalg.norm(np.asarray(target_xy) - start_xy)) / 10):.0f}",
        "size": size,
        "color": color,
        "category": category,
        "article": _article(size),
    }
    words["desc"] = _DESC[int(rng.integers(len(_DESC)))].format(**words)
    words["lm"] = ""
    if landmarks:
        pos = np.array([lm["position"][:2] for lm in landmarks], dtype=float)
        d = np.linalg.norm(pos - np.asarray(target_xy, float)[None], axis=1)
        k = int(np.argmin(d))
        if d[k] <= LANDMARK_NEAR_M and rng.random() < 0.8:
            lm = _LANDMARK[int(rng.integers(len(_LANDMARK)))]
            words["lm"] = lm.format(lm=landmarks[k]["name"], lm_dist=f"{10 * round(d[k] / 10):.0f}")
    t = int(rng.integers(len(_TEMPLATES)))
    words["article"] = _article(words["color"]) if t == 4 else words["article"]
    text = _TEMPLATES[t].format(**words)
    return " ".join(text.split()), t
