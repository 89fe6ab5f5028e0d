"""Watching the agent (`video.*`): at chosen evaluations, one of that evaluation's own test episodes,
played again alone from the same start seed, as an animated GIF in the run's `videos/`. Each frame
is captioned with the step, the return so far and the chosen action, over a bar of the Q-values
per action. The camera game's rounds are one step each, so there it is a strip of the last test
hands instead (the photo, the agent's hand, the outcome, the Q-values): a picture read at once.

GIF, not MP4: MLflow's artifact view shows a GIF in place, as an image, and Pillow (matplotlib's
own dependency) writes it, so no ffmpeg. Filming happens at the chosen evaluations only, never in
the training loop. Each file keeps to `video.max_frames` frames and `video.max_bytes` bytes (frames
are thinned until it fits). A film that fails, however (a full disk, an env whose render raises), warns once and
the run goes on without videos: a video is a picture, not a result. Files are named by their step, so a resumed run that films an
evaluation again replaces its file; it never holds two.
"""

import functools
import io
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from omegaconf import DictConfig
from PIL import Image, ImageDraw, ImageFont, ImageSequence

from daqn import stopwatch
from daqn.errors import ConfigError, boolean, positive_int

if TYPE_CHECKING:  # torch and gymnasium: imported where a film is made, not by the analysis that tiles films
    import gymnasium as gym
    from torch import nn

    from daqn.evaluate import Evaluator

log = logging.getLogger(__name__)

FOLDER = "videos"  # the run's artifact folder
FPS, MAX_BYTES = 15, 3_000_000  # a study's side-by-side film (each run's follow video.fps and video.max_bytes)
WHEN = ("first", "middle", "last")  # evaluations `video.at` may name besides a step
WIDTH = 320  # every picture is scaled to about this width (whole multiples up, halves down), so captions stay legible
STRIP_TILE, STRIP_ROW = 192, 6  # a strip's hands: pixels wide each, and how many to a row
# A caption's Q-value bars: each action's name and value keep this room (an 11-pixel font: 12 letters of a name,
# "-1.23e+05" of a value), and no caption is narrower than what leaves its bars 40 pixels
LABEL_WIDTH, VALUE_WIDTH = 78, 60
MIN_CAPTION_WIDTH = 8 + LABEL_WIDTH + 40 + VALUE_WIDTH
INK, PAPER, CHOSEN, OTHER = (20, 20, 20), (250, 250, 250), (214, 96, 77), (160, 160, 160)


def file_name(step: int, suffix: str = ".gif") -> str:
    return f"step{step:08d}{suffix}"


def step_of(name: str) -> int:
    """The DQN step a video's file name gives (file_name's inverse)."""
    return int(Path(name).stem.removeprefix("step"))


def evaluation_steps(steps: int, every: int) -> list[int]:
    """The DQN steps at which a run evaluates (daqn.dqn.loop: 0, every `every`, and the last)."""
    return sorted(set(range(0, steps + 1, every)) | {steps})


def filmed_steps(at: Sequence[str | int], steps: int, every: int) -> set[int]:
    """The evaluations `video.at` chooses: first, middle, last, or a step at which the run evaluates."""
    evaluations = evaluation_steps(steps, every)
    named = {"first": evaluations[0], "middle": evaluations[len(evaluations) // 2], "last": evaluations[-1]}
    return {named[item] if isinstance(item, str) else int(item) for item in at}


def check_video(video: DictConfig, steps: int, every: int, can_film: bool, env: str, filmable: Callable[[], list[str]]) -> None:
    """Refuse, before any work, settings no run could film with; with `video.record` on an env that
    cannot render its frames (`can_film`), name the envs that can (`filmable()`: it loads every shipped env's
    plug-in, seconds, so only for the refusal)."""
    boolean(video.record, "video.record")
    for key in ("max_frames", "max_bytes", "fps", "hands"):
        positive_int(video[key], f"video.{key}")
    evaluations = evaluation_steps(steps, every)
    for item in video.at:
        if not (item in WHEN or (isinstance(item, int) and not isinstance(item, bool) and item in evaluations)):
            shown = ", ".join(map(str, evaluations[:6])) + (", …" if len(evaluations) > 6 else "")
            raise ConfigError(
                f"video.at holds {item!r}; valid: {', '.join(WHEN)}, or a step at which the run evaluates ({shown})"
            )
    if video.record and not can_film:
        raise ConfigError(f"video.record=true but env {env} cannot render its frames; envs that can: {', '.join(filmable())}")


@dataclass
class Frame:
    picture: np.ndarray  # what the agent faced, HxWx3 uint8
    q: np.ndarray  # its Q-values there
    action: int  # the action it took
    returned: float  # the return so far, this step's reward included
    over: bool = False  # the episode ended here (not the film's frame cap)


class Film(Protocol):
    """What `video.record` makes of an evaluation: a file in `out`, named by the DQN step."""

    def __call__(self, qnet: "nn.Module", step: int, out: Path) -> Path: ...

    def close(self) -> None: ...


@functools.cache  # a film draws its captions' text hundreds of times in two sizes
def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size)


def scaled(picture: np.ndarray, width: int = WIDTH) -> np.ndarray:
    """`picture` at about `width` pixels wide: a whole multiple up (crisp cells), or halved down."""
    factor = max(1, width // picture.shape[1])
    if factor > 1:  # each pixel a factor x factor block (4x np.kron's speed)
        picture = picture.repeat(factor, axis=0).repeat(factor, axis=1)
    return shrunk(picture, width)


def shrunk(picture: np.ndarray, width: int = WIDTH) -> np.ndarray:
    """`picture` halved until it is at most about `width` pixels wide: what a film keeps of each frame it plays (a
    whole episode of CartPole's 600-pixel frames held at full size cost a job 220 MiB)."""
    while picture.shape[1] > 1.5 * width:
        picture = picture[::2, ::2]
    return np.ascontiguousarray(picture)


def value_text(value: float) -> str:
    return f"{value:.3g}"


def bar_fraction(value: float, low: float, high: float) -> float:
    """How much of a bar's room `value` fills: a tenth for the lowest Q-value here, all of it for the highest; equal,
    infinite or NaN values (a diverged network is still filmed) a tenth."""
    span = high - low
    if not (np.isfinite(value) and np.isfinite(span)) or span <= 0:
        return 0.1
    return 0.1 + 0.9 * min(1.0, max(0.0, (value - low) / span))


def q_bars(draw: ImageDraw.ImageDraw, box: tuple[int, int, int, int], q: np.ndarray, chosen: int, names: list[str]) -> None:
    """One bar per action in `box` (left, top, right, bottom), its length the Q-value's place between
    the lowest and the highest here; the chosen action's in colour. The names and values keep their room, the bars
    get what is left (none in a box too narrow: never a negative length)."""
    left, top, right, _ = box
    font, label_width, row = _font(11), LABEL_WIDTH, 14
    finite = q[np.isfinite(q)]
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    room = max(0, right - left - label_width - VALUE_WIDTH)
    for a, value in enumerate(q):
        y = top + a * row
        draw.text((left, y), names[a][:12], fill=INK, font=font)
        length = int(room * bar_fraction(float(value), low, high))
        if length > 0:
            draw.rectangle(
                (left + label_width, y + 2, left + label_width + length - 1, y + row - 3), fill=CHOSEN if a == chosen else OTHER
            )
        draw.text((left + label_width + length + 4, y), value_text(float(value)), fill=INK, font=font)


def wrapped(line: str, width: float, font: ImageFont.ImageFont | ImageFont.FreeTypeFont) -> list[str]:
    """`line` in lines that fit `width` pixels, broken where its parts are (two spaces), never inside a part."""
    lines: list[str] = []
    for part in line.split("  "):
        if lines and font.getlength(f"{lines[-1]}  {part}") <= width:
            lines[-1] = f"{lines[-1]}  {part}"
        else:
            lines.append(part)
    return lines


def captioned(picture: np.ndarray, line: str, q: np.ndarray, chosen: int, names: list[str], width: int = WIDTH) -> Image.Image:
    """`picture` (scaled to about `width`) over its caption: the line of text (wrapped to fit), then the Q-values'
    bars. The caption is at least `width` wide whatever the picture's size (a narrower picture is centred over it),
    so a small photo's bars keep their room."""
    picture = scaled(picture, width)
    width = max(picture.shape[1], width, MIN_CAPTION_WIDTH)
    font = _font(12)
    lines = wrapped(line, width - 8, font)
    text_height = 3 + 16 * len(lines)
    canvas = Image.new("RGB", (width, picture.shape[0] + text_height + 2 + 14 * len(q)), PAPER)
    canvas.paste(Image.fromarray(picture), ((width - picture.shape[1]) // 2, 0))
    draw = ImageDraw.Draw(canvas)
    draw.multiline_text((4, picture.shape[0] + 3), "\n".join(lines), fill=INK, font=font, spacing=4)
    q_bars(draw, (4, picture.shape[0] + text_height + 1, width - 4, canvas.height), q, chosen, names)
    return canvas


def episode_over(last: Image.Image, returned: float) -> Image.Image:
    """A film's closing frame: its last picture faded, `episode over` and the return across it."""
    card = Image.blend(last.convert("RGB"), Image.new("RGB", last.size, PAPER), 0.6)
    draw, font = ImageDraw.Draw(card), _font(16)
    text = f"episode over\nreturn {returned:g}"
    box = draw.multiline_textbbox((0, 0), text, font=font, align="center", spacing=6)
    left, top = (card.width - (box[2] - box[0])) // 2, (card.height - (box[3] - box[1])) // 3
    draw.multiline_text((left, top), text, fill=INK, font=font, align="center", spacing=6)
    return card


def padded(pictures: Sequence[Image.Image]) -> list[Image.Image]:
    """`pictures` on canvases of one size, the largest's (each in its top left corner): a GIF's frames and a strip's
    tiles must match, though a caption that wraps makes one taller."""
    width, height = max(p.width for p in pictures), max(p.height for p in pictures)
    if all(p.size == (width, height) for p in pictures):
        return list(pictures)
    out = []
    for picture in pictures:
        canvas = Image.new("RGB", (width, height), PAPER)
        canvas.paste(picture, (0, 0))
        out.append(canvas)
    return out


def paletted(pictures: list[Image.Image]) -> list[Image.Image]:
    """`pictures` as GIF frames, each with its own fast-octree palette: with Pillow's own conversion of an RGB frame
    (median cut) a Breakout film's frame took 16 ms to write here, most of a filmed evaluation's time; with this, 7 ms,
    and the frames keep their look (a mean error of 0.3 in 255, the most 15, on the captions' anti-aliased text)."""
    return [picture.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE) for picture in pictures]


def write_gif(pictures: list[Image.Image], path: Path, fps: int, max_bytes: int) -> Path:
    """An animated GIF of `pictures` at `fps`, looping; every other frame dropped (and each shown
    twice as long) until it fits in `max_bytes`."""
    kept, duration = paletted(padded(pictures)), 1000 / fps
    while True:
        buffer = io.BytesIO()
        kept[0].save(buffer, "GIF", save_all=True, append_images=kept[1:], duration=int(duration), loop=0)
        if buffer.tell() <= max_bytes or len(kept) == 1:
            break
        kept, duration = kept[::2], duration * 2
    if len(kept) < len(pictures):
        log.info("video %s: %d of %d frames kept to fit %d bytes", path.name, len(kept), len(pictures), max_bytes)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buffer.getvalue())
    return path


class Episode:
    """One test episode played again alone (`make` a rendering env like the evaluation's, the start
    seed `seed`, the same greedy policy, or with `epsilon` its random actions from a generator of
    that seed), filmed from the env's own render, at most `max_frames` frames."""

    def __init__(
        self,
        make: Callable[[], "gym.Env"],
        seed: int,
        names: Callable[["gym.Env"], list[str]],
        video: DictConfig,
        epsilon: float = 0.0,
    ):
        self.make, self.seed, self.names, self.video, self.epsilon = make, seed, names, video, epsilon
        self.env: gym.Env | None = None  # made at the first film, kept

    def play(self, qnet: "nn.Module") -> list[Frame]:
        import torch

        from daqn import dense

        if self.env is None:
            self.env = self.make()
        env = self.env
        device = next(qnet.parameters()).device
        forward = dense.forward_of(qnet)
        rng = np.random.default_rng(self.seed)
        obs, _ = env.reset(seed=self.seed)
        frames: list[Frame] = []
        returned, done = 0.0, False
        while not done and len(frames) < self.video.max_frames:
            picture = env.render()
            with torch.no_grad():
                q = forward(torch.as_tensor(np.asarray(obs)[None], device=device))[0].cpu().numpy()
            action = int(q.argmax())
            if self.epsilon > 0 and rng.random() < self.epsilon:
                action = int(rng.integers(len(q)))
            obs, reward, terminated, truncated, _ = env.step(action)
            returned += float(reward)
            done = terminated or truncated
            frames.append(Frame(shrunk(np.asarray(picture)), q, action, returned, over=done))
        return frames

    def __call__(self, qnet: "nn.Module", step: int, out: Path) -> Path:
        frames = self.play(qnet)
        assert self.env is not None
        names = self.names(self.env)
        pictures = [
            captioned(f.picture, f"step {step:,}  t {t}  return {f.returned:g}  {names[f.action]}", f.q, f.action, names)
            for t, f in enumerate(frames, start=1)
        ]
        if frames and frames[-1].over:  # held last in a side-by-side film while the other methods play on
            pictures.append(episode_over(pictures[-1], frames[-1].returned))
        return write_gif(pictures, out / file_name(step), self.video.fps, self.video.max_bytes)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


class Strip:
    """The last `len(pictures)` rounds of a one-step game's evaluation, side by side in one PNG: each
    photo with the agent's hand, the opponent's, the outcome and the Q-values."""

    def __init__(
        self, pictures: np.ndarray, opponents: np.ndarray, names: list[str], outcome: Callable[[int, int], "np.ndarray | int"]
    ):
        self.pictures, self.opponents, self.names, self.outcome = pictures, opponents, names, outcome

    def __call__(self, qnet: "nn.Module", step: int, out: Path) -> Path:
        import torch

        from daqn import dense

        device = next(qnet.parameters()).device
        with torch.no_grad():
            q = dense.forward_of(qnet)(torch.as_tensor(self.pictures, device=device)).cpu().numpy()
        words = {1: "win", 0: "draw", -1: "loss"}
        tiles = []
        for picture, values, opponent in zip(self.pictures, q, self.opponents, strict=True):
            chosen = int(values.argmax())
            result = words[int(self.outcome(int(opponent), chosen))]
            line = f"step {step:,}  {self.names[chosen]} vs {self.names[int(opponent)]}: {result}"
            tiles.append(captioned(picture, line, values, chosen, self.names, STRIP_TILE))
        tiles = padded(tiles)
        width, height = tiles[0].size
        rows = -(-len(tiles) // STRIP_ROW)
        strip = Image.new("RGB", (width * min(len(tiles), STRIP_ROW), height * rows), PAPER)
        for k, tile in enumerate(tiles):
            strip.paste(tile, (width * (k % STRIP_ROW), height * (k // STRIP_ROW)))
        path = out / file_name(step, ".png")
        path.parent.mkdir(parents=True, exist_ok=True)
        strip.save(path)
        return path

    def close(self) -> None:
        pass


class Filmed:
    """An evaluator that, at the chosen steps, also films (`film`) and logs the file to the run (`log`) before
    the loop goes on, so that a checkpoint after the evaluation never precedes its video."""

    def __init__(
        self,
        evaluator: "Evaluator",
        film: Film,
        steps: set[int],
        step_now: Callable[[], int],
        out: Path,
        log_file: Callable[[Path], None],
    ):
        self.evaluator, self.film, self.steps, self.step_now = evaluator, film, steps, step_now
        self.out, self.log_file, self.failed = out / FOLDER, log_file, False

    def __call__(self, qnet: "nn.Module") -> dict[str, float]:
        return self.scored(qnet, self.evaluator(qnet))

    def scored(self, qnet: "nn.Module", metrics: dict[str, float]) -> dict[str, float]:
        """After the wrapped evaluator's `metrics` (computed here, or by a lockstep group's evaluation, evaluate.Together):
        the film, where this step is filmed."""
        step = self.step_now()
        if step in self.steps and not self.failed:
            with stopwatch.stage("video"):
                try:
                    self.log_file(self.film(qnet, step, self.out))
                except Exception as error:  # a full disk, an env whose render fails, a bug of ours: a video is no result
                    log.warning("no video of step %d (%s: %s); the run goes on without videos", step, type(error).__name__, error)
                    log.debug("the film's failure", exc_info=True)
                    self.failed = True
        return metrics

    def artifacts(self, qnet: "nn.Module", out: Path) -> list[Path]:
        return self.evaluator.artifacts(qnet, out)

    def close(self) -> None:
        self.evaluator.close()
        self.film.close()


def frames_of(path: Path) -> list[Image.Image]:
    """A GIF's frames, or a still picture as one frame."""
    with Image.open(path) as opened:
        return [frame.convert("RGB") for frame in ImageSequence.Iterator(opened)]


def side_by_side(files: list[Path], labels: list[str], out: Path, fps: int, max_bytes: int) -> Path:
    """The methods' films in one artifact, under a caption row naming each: GIFs side by side, frame by
    frame (a shorter one holds its last frame: `episode over` where its episode ended), or stills (strips) one above
    another."""
    films = [frames_of(f) for f in files]
    moving = any(len(frames) > 1 for frames in films)
    font, label_height = _font(14), 22
    if moving:
        width = sum(frames[0].width for frames in films)
        height = label_height + max(frames[0].height for frames in films)
        pictures = []
        for k in range(max(len(frames) for frames in films)):
            canvas = Image.new("RGB", (width, height), PAPER)
            draw, x = ImageDraw.Draw(canvas), 0
            for frames, label in zip(films, labels, strict=True):
                canvas.paste(frames[min(k, len(frames) - 1)], (x, label_height))
                draw.text((x + 4, 3), label, fill=INK, font=font)
                if x:
                    draw.line((x, 0, x, height), fill=INK)
                x += frames[0].width
            pictures.append(canvas)
        return write_gif(pictures, out.with_suffix(".gif"), fps, max_bytes)
    stills = [frames[0] for frames in films]
    canvas = Image.new("RGB", (max(s.width for s in stills), sum(label_height + s.height for s in stills)), PAPER)
    draw, y = ImageDraw.Draw(canvas), 0
    for still, label in zip(stills, labels, strict=True):
        draw.text((4, y + 3), label, fill=INK, font=font)
        canvas.paste(still, (0, y + label_height))
        y += label_height + still.height
    path = out.with_suffix(".png")
    canvas.save(path)
    return path
