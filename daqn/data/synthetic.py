"""The embedded default rock-paper-scissors image set, generated deterministically.

The paper's 50k camera photos are private, so we draw our own: a hand (palm, five fingers
with per-finger extension, thumb, forearm and sleeve) over one of several cluttered indoor
scenes, then degrade the picture as a cheap camera would. What varies, per image:
scene and camera framing, clutter, skin tone, sleeve colour and pattern, left or right
hand, position, height, scale and rotation, finger spread, gestures caught mid-change,
light falling across the hand and skin grain, lighting, white balance, blur, sensor noise and
JPEG compression. Background images use the same scenes and camera with no hand.

Rooms vary in brightness more than in hue and hold wood-, cardboard- and skin-coloured things,
and hands carry shading and grain, so hands are not the only smooth, skin-coloured regions in a
picture (which let an unrelated corpus, MNIST strokes, beat the game's own images); 32 scenes keep
background-only pretraining from memorising the rooms (`python -m daqn.commands.probe` measures it).

Image i depends only on (seed, i), so any number of workers produce the same set.
"""

import math
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from daqn.data.classes import CLASSES, HANDS
from daqn.terminal import Progress

# Finger extension (thumb, index, middle, ring, little): 1 = straight, 0 = curled into the palm.
GESTURES = {
    "rock": np.array([0.15, 0.0, 0.0, 0.0, 0.0]),
    "paper": np.array([1.0, 1.0, 1.0, 1.0, 1.0]),
    "scissors": np.array([0.1, 1.0, 1.0, 0.0, 0.0]),
}
# Skin tones (BGR), light to dark; each image jitters around one.
SKIN = np.array(
    [
        [189, 224, 255],
        [160, 200, 241],
        [134, 180, 224],
        [110, 160, 198],
        [84, 128, 176],
        [60, 98, 141],
        [45, 72, 107],
        [35, 55, 80],
    ],
    dtype=np.float64,
)
# Finger base x (palm widths, thumb side first), length and width relative to the palm.
FINGER_X = np.array([-0.36, -0.12, 0.12, 0.36])
FINGER_LEN = np.array([1.0, 1.12, 1.04, 0.82])
FINGER_W = np.array([0.2, 0.21, 0.19, 0.17])

VERSION = 5  # bump when a change alters the images: cached sets are keyed by it
SCENES = 32  # distinct backgrounds: too few and an auto-encoder memorises rooms instead of learning images
SCENE_SCALE = 1.6  # scenes are larger than a frame so the camera can move over them


def _color(rng, low=0, high=255):
    """A muted colour, as paint, wood and fabric are: a grey level plus some saturation."""
    grey = rng.uniform(low, high)
    hue = rng.uniform(low, high, 3)
    return tuple(int(c) for c in grey + rng.uniform(0.15, 0.6) * (hue - grey))


def make_scene(seed: int, index: int, size: int) -> np.ndarray:
    """One indoor scene (wall, floor, furniture, posters, shelves, a window), larger than a frame."""
    rng = np.random.default_rng([seed, 7919, index])
    side = int(size * SCENE_SCALE)
    top, bottom = np.array(_color(rng, 40, 230)), np.array(_color(rng, 40, 230))
    ramp = np.linspace(0.0, 1.0, side)[:, None, None]
    scene = (top * (1 - ramp) + bottom * ramp).repeat(side, axis=1)
    scene = np.ascontiguousarray(scene.astype(np.uint8))
    floor = int(side * rng.uniform(0.6, 0.85))
    scene[floor:] = _color(rng, 20, 200)
    for _ in range(rng.integers(4, 9)):  # furniture, posters, boxes
        x0, y0 = rng.integers(0, side, 2)
        w, h = rng.integers(side // 10, side // 2, 2)
        cv2.rectangle(scene, (int(x0), int(y0)), (int(x0 + w), int(y0 + h)), _color(rng), -1)
        if rng.random() < 0.5:  # striped or shelved surface
            for k in range(int(y0), int(y0 + h), int(rng.integers(4, 14))):
                cv2.line(scene, (int(x0), k), (int(x0 + w), k), _color(rng), 1)
    for _ in range(rng.integers(2, 6)):  # lamps, plates, clocks
        centre = tuple(int(v) for v in rng.integers(0, side, 2))
        cv2.circle(scene, centre, int(rng.integers(side // 30, side // 8)), _color(rng), -1, cv2.LINE_AA)
    for _ in range(rng.integers(0, 3)):  # cables, edges, frames
        p, q = rng.integers(0, side, (2, 2))
        cv2.line(scene, tuple(int(v) for v in p), tuple(int(v) for v in q), _color(rng), int(rng.integers(1, 4)), cv2.LINE_AA)
    for _ in range(rng.integers(1, 4)):  # wood, cardboard, a face or an arm: real rooms hold skin-coloured things
        centre = tuple(int(v) for v in rng.integers(0, side, 2))
        axes = tuple(int(v) for v in rng.integers(side // 20, side // 6, 2))
        tone = SKIN[rng.integers(len(SKIN))] * rng.uniform(0.8, 1.15)
        cv2.ellipse(
            scene,
            centre,
            axes,
            float(rng.uniform(0, 180)),
            0,
            360,
            tuple(float(c) for c in np.clip(tone, 0, 255)),
            -1,
            cv2.LINE_AA,
        )
    if rng.random() < 0.6:  # a bright window
        x0, y0 = rng.integers(0, side * 3 // 4, 2)
        cv2.rectangle(scene, (int(x0), int(y0)), (int(x0 + side // 4), int(y0 + side // 5)), (235, 240, 245), -1)
    # Surfaces vary mostly in brightness (shading, grain), little in hue, as photographed rooms do.
    grain = rng.normal(0, 9, (side // 8, side // 8, 1)) + rng.normal(0, 2.5, (side // 8, side // 8, 3))
    texture = cv2.resize(grain, (side, side), interpolation=cv2.INTER_CUBIC)
    return np.clip(scene + texture, 0, 255).astype(np.uint8)


def _capsule(img, p, q, width, color):
    cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), color, max(1, int(width)), cv2.LINE_AA)


def _hand(img: np.ndarray, rng: np.random.Generator, label: str, mid_change: float) -> np.ndarray:
    """Draw a hand showing `label` (blended towards another gesture with probability `mid_change`);
    return the mask of the pixels it covers."""
    size = img.shape[0]
    extension = GESTURES[label].copy()
    if rng.random() < mid_change:  # caught mid-change: partly still the previous gesture
        other = GESTURES[rng.choice([g for g in HANDS if g != label])]
        t = rng.uniform(0.7, 0.9)
        extension = t * extension + (1 - t) * other
    extension = np.clip(extension + rng.normal(0, 0.06, 5), 0, 1)

    palm = size * rng.uniform(0.2, 0.3)  # palm width in pixels: distance to camera
    angle = math.radians(rng.uniform(-30, 30))  # wrist rotation
    mirror = -1.0 if rng.random() < 0.5 else 1.0  # left or right hand
    wrist = np.array([rng.uniform(0.3, 0.7) * size, rng.uniform(0.7, 1.05) * size])  # height and position
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])

    def to_px(x, y):  # hand frame (palm widths, y up from the wrist) -> image pixels
        return wrist + palm * (rot @ np.array([mirror * x, -y]))

    skin = SKIN[rng.integers(len(SKIN))] * rng.uniform(0.85, 1.12) + rng.normal(0, 8, 3)
    skin_c = tuple(float(c) for c in np.clip(skin, 0, 255))
    shade = tuple(float(c) for c in np.clip(skin * 0.85, 0, 255))  # creases and finger edges, not cartoon outlines
    before = img.copy()

    # Forearm, then a sleeve over it.
    _capsule(img, to_px(0, -0.2), to_px(0, -2.6), palm * 0.85, skin_c)
    sleeve = _color(rng, 0, 255)
    start = rng.uniform(-1.4, -0.5)
    _capsule(img, to_px(0, start), to_px(0, -3.0), palm * 1.05, sleeve)
    if rng.random() < 0.4:  # striped sleeve
        stripe = _color(rng)
        for y in np.arange(start - 0.15, -3.0, -0.3):
            _capsule(img, to_px(-0.5, y), to_px(0.5, y), palm * 0.08, stripe)

    # Palm: a rounded quadrilateral, with an outline for shading.
    corners = np.array([to_px(x, y) for x, y in [(-0.45, 0.0), (0.45, 0.0), (0.52, 1.05), (-0.5, 1.08)]], np.int32)
    cv2.fillPoly(img, [corners], skin_c, cv2.LINE_AA)
    cv2.polylines(img, [corners], True, shade, max(1, int(palm * 0.04)), cv2.LINE_AA)

    spread = rng.uniform(12, 24)
    scissor_v = rng.uniform(10, 20)
    for k in range(4):  # index, middle, ring, little
        e = extension[k + 1]
        v_sign = (2 * k - 1) if label == "scissors" and k < 2 else 0  # the V of scissors: index and middle apart
        tilt = math.radians(((k - 1.5) * spread + v_sign * scissor_v) * e)
        base = np.array([FINGER_X[k], 1.02])
        length = FINGER_LEN[k] * (0.28 + 0.72 * e)  # a curled finger shows only its knuckle
        tip = base + length * np.array([math.sin(tilt), math.cos(tilt)])
        width = FINGER_W[k] * palm
        _capsule(img, to_px(*base), to_px(*tip), width + 2, shade)
        _capsule(img, to_px(*base), to_px(*tip), width, skin_c)
        if e < 0.5:  # fold line of the curled finger across the palm
            _capsule(img, to_px(base[0] - 0.1, 0.82), to_px(base[0] + 0.1, 0.82), max(1, palm * 0.03), shade)

    e = extension[0]  # thumb: out to the side when open, across the palm when curled
    base = np.array([-0.48, 0.3])
    tip = base + np.array([-0.25 + 0.85 * (1 - e), 0.45 + 0.25 * e]) * (0.7 + 0.3 * e)
    _capsule(img, to_px(*base), to_px(*tip), palm * 0.27, shade)
    _capsule(img, to_px(*base), to_px(*tip), palm * 0.24, skin_c)
    mask = (img != before).any(axis=2)
    _light_skin(img, mask, rng)
    return mask


def _light_skin(img: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> None:
    """Light falling across the hand from one side, and skin grain: a real hand is not one flat colour."""
    h, w = mask.shape
    direction = rng.uniform(0, 2 * math.pi)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    ramp = (xx * math.cos(direction) + yy * math.sin(direction)).astype(np.float32)
    ramp = (ramp - ramp[mask].min()) / max(float(np.ptp(ramp[mask])), 1e-6)
    low, high = rng.uniform(0.65, 0.9), rng.uniform(1.0, 1.2)
    grain = cv2.resize(rng.normal(0, 0.05, (max(2, h // 6), max(2, w // 6))), (w, h), interpolation=cv2.INTER_CUBIC)
    light = (low + (high - low) * ramp) * (1 + grain.astype(np.float32))
    img[mask] = np.clip(img[mask] * light[mask][:, None], 0, 255).astype(np.uint8)


def _camera(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Lighting, white balance, blur, sensor noise and JPEG compression."""
    x = img.astype(np.float32) / 255.0
    gain = rng.uniform(0.55, 1.35)
    balance = rng.uniform(0.8, 1.2, 3).astype(np.float32)
    x = np.power(np.clip(x * gain * balance, 0, 1), rng.uniform(0.75, 1.35))
    _h, w = x.shape[:2]
    if rng.random() < 0.5:  # uneven light from one side
        ramp = np.linspace(rng.uniform(0.6, 1.0), rng.uniform(1.0, 1.3), w, dtype=np.float32)
        x = x * (ramp[None, :, None] if rng.random() < 0.5 else ramp[:, None, None])
    sigma = rng.uniform(0, 1.2)
    if sigma > 0.3:
        x = cv2.GaussianBlur(x, (0, 0), sigma)
    x = x + rng.normal(0, rng.uniform(0.005, 0.04), x.shape).astype(np.float32)
    out = (np.clip(x, 0, 1) * 255).astype(np.uint8)
    quality = int(rng.integers(30, 95))
    _, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR))


def render(seed: int, index: int, label: int, size: int, scenes: list[np.ndarray], mid_change: float = 0.2) -> np.ndarray:
    """Image `index` of the set: class `label` (an index into CLASSES), size x size x 3 RGB uint8."""
    return render_with_mask(seed, index, label, size, scenes, mid_change)[0]


def render_with_mask(
    seed: int, index: int, label: int, size: int, scenes: list[np.ndarray], mid_change: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """`render`'s image and the pixels the hand covers (for measuring how hands differ from scenes)."""
    rng = np.random.default_rng([seed, index])
    scene = scenes[rng.integers(len(scenes))]
    crop = int(size * rng.uniform(1.0, SCENE_SCALE * 0.95))  # camera zoom
    x0, y0 = rng.integers(0, scene.shape[0] - crop + 1, 2)
    img = cv2.resize(scene[y0 : y0 + crop, x0 : x0 + crop], (size, size), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        img = img[:, ::-1]
    img = np.ascontiguousarray(img)
    for _ in range(rng.integers(0, 3)):  # clutter in front of the scene
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        axes = tuple(int(v) for v in rng.integers(size // 30 + 1, size // 8, 2))
        cv2.ellipse(img, centre, axes, float(rng.uniform(0, 180)), 0, 360, _color(rng), -1, cv2.LINE_AA)
    hand = _hand(img, rng, CLASSES[label], mid_change) if CLASSES[label] != "background" else np.zeros((size, size), bool)
    rgb = cv2.cvtColor(_camera(img, rng), cv2.COLOR_BGR2RGB)
    return rgb, hand


def labels_for(count: int) -> np.ndarray:
    """Balanced classes in a fixed interleaved order: image i has class i mod 4."""
    return np.arange(count, dtype=np.int64) % len(CLASSES)


class Rendered:
    """Images `indices` of the generated set, rendered when read: `rendered[k]` is image `indices[k]`,
    exactly as `generate` makes it, without generating the rest of the set."""

    dtype = np.dtype(np.uint8)

    def __init__(self, indices, size: int, seed: int, mid_change: float = 0.2):
        self.indices = np.asarray(indices, dtype=np.int64)
        self.size, self.seed, self.mid_change = size, seed, mid_change
        self.shape = (len(self.indices), size, size, 3)
        self._scenes: list[np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> np.ndarray:
        if self._scenes is None:
            self._scenes = [make_scene(self.seed, s, self.size) for s in range(SCENES)]
        i = int(self.indices[k])
        return render(self.seed, i, i % len(CLASSES), self.size, self._scenes, self.mid_change)


def _render_chunk(args) -> np.ndarray:
    seed, start, stop, size, mid_change = args
    chunk = Rendered(range(start, stop), size, seed, mid_change)
    return np.stack([chunk[k] for k in range(len(chunk))])


def generate(count: int, size: int, seed: int, workers: int = 2, mid_change: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """`count` images (N, size, size, 3) uint8 and their labels; the same for any `workers`."""
    chunk = 2000
    jobs = [(seed, s, min(s + chunk, count), size, mid_change) for s in range(0, count, chunk)]
    parts = []
    with Progress(count, "generating hand images", "images") as progress:
        if workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(workers) as pool:
                for part in pool.map(_render_chunk, jobs):
                    parts.append(part)
                    progress.advance(len(part))
        else:
            for job in jobs:
                parts.append(_render_chunk(job))
                progress.advance(len(parts[-1]))
    return np.concatenate(parts), labels_for(count)
