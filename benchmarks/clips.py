"""Benchmark clips with ground-truth boxes, written as real video files that `glopro detect` and
`glopro track` read (H.264 MP4 + ``intrinsics.json`` + ``gt.json``).

- ``real_clip``: one annotated photo (``real_material``) on a large canvas of brick and gravel
  textures, seen by a virtual camera that pans and zooms out until its people are ~40 px tall;
  the other photos' people are pasted around it as distractors (some pop in mid-clip, one
  slides across), with object distractors a detector may take for people: lamp posts, bollards,
  bags, litter, and skimage's rocket, coffee cup and cat.
- ``synth_clip``: a synthetic wide shot rendered with ``synth/`` (the open body model): a static
  camera, people 50–150 px tall walking far away, one popping in mid-clip, poles and bags.

``gt.json``: ``{"name", "size": [W, H], "fps", "frames", "items": [{"id", "kind": "person" |
"object", "what", "partial", "boxes": [[x0, y0, x1, y1] | null, ...]}]}``, one box per frame in
frame pixels (unclipped: a box may leave the frame; null: not in the scene at that frame).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from glopro_cli.io.video import H264Writer

FPS = 30.0
SIZE = (768, 576)  # the street footage of issue 14 is 768x576


@dataclass
class Item:
    """One thing in a clip: a person or an object, with its box per frame."""

    id: int
    kind: str  # person | object
    what: str
    partial: bool = False
    boxes: list = field(default_factory=list)


def write_clip(folder: Path, name: str, frames, items: list[Item], size=SIZE, fps: float = FPS) -> Path:
    """Encode ``frames`` (iterable of RGB uint8) and write ``gt.json`` and ``intrinsics.json``
    (a plausible focal: the clips are watched by a static camera) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    w, h = size
    n = 0
    with H264Writer(folder / "video.mp4", w, h, fps) as out:
        for rgb in frames:
            out.write(rgb)
            n += 1
    gt = {"name": name, "size": [w, h], "fps": fps, "frames": n, "items": [item.__dict__ for item in items]}
    (folder / "gt.json").write_text(json.dumps(gt))
    f = 0.9 * w
    (folder / "intrinsics.json").write_text(json.dumps({"fx": f, "fy": f, "cx": w / 2, "cy": h / 2, "width": w, "height": h}))
    return folder


def read_gt(folder: Path) -> dict:
    return json.loads((Path(folder) / "gt.json").read_text())


# -- the photo clips ----------------------------------------------------------------------------
CANVAS_PERSON = 400.0  # canvas height of the photo's tallest whole person
START_PX, END_PX = 150.0, 42.0  # that person's height in the first and the last frame


@dataclass
class Sprite:
    """An RGBA patch placed on the canvas at ``xy`` (its top-left, canvas px) with ``scale``
    (canvas px per patch px), shown from frame ``on`` to ``off``, moving ``velocity`` canvas px
    per frame; ``items`` maps its annotated boxes (patch px) to clip items."""

    rgba: np.ndarray
    xy: np.ndarray
    scale: float
    on: int = 0
    off: int = 10**9
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    items: list[tuple[Item, np.ndarray]] = field(default_factory=list)

    def at(self, k: int) -> np.ndarray:
        return self.xy + k * self.velocity

    def size(self) -> np.ndarray:
        return np.array(self.rgba.shape[1::-1]) * self.scale


def _texture(rng: np.random.Generator, gray: np.ndarray, shape, tint, tile: float) -> np.ndarray:
    """A tinted, tiled grey texture over ``shape`` (h, w) with a slow brightness drift."""
    t = cv2.resize(gray, None, fx=tile, fy=tile, interpolation=cv2.INTER_AREA if tile < 1 else cv2.INTER_LINEAR)
    t = np.concatenate([t, t[:, ::-1]], 1)
    t = np.concatenate([t, t[::-1]], 0)  # mirrored tiles: no seams
    reps = (math.ceil(shape[0] / t.shape[0]), math.ceil(shape[1] / t.shape[1]))
    g = np.tile(t, reps)[: shape[0], : shape[1]].astype(np.float32) / 255.0
    drift = cv2.resize(rng.uniform(0.8, 1.15, (6, 8)).astype(np.float32), shape[::-1], interpolation=cv2.INTER_CUBIC)
    return np.clip(g[..., None] * np.asarray(tint, np.float32)[None, None] * drift[..., None], 0, 255).astype(np.uint8)


def _feathered(rgb: np.ndarray, box, grow: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """The patch around ``box`` grown by ``grow`` per side, with an alpha that fades at its
    border (pasted people keep a little of their own background). Returns (rgba, the patch's
    box in the photo)."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = box
    gx, gy = grow * (x1 - x0), grow * (y1 - y0)
    X0, Y0, X1, Y1 = int(max(0, x0 - gx)), int(max(0, y0 - gy)), int(min(w, x1 + gx)), int(min(h, y1 + gy))
    patch = rgb[Y0:Y1, X0:X1]
    ph, pw = patch.shape[:2]
    r = max(2, int(0.06 * min(ph, pw)))
    a = np.zeros((ph, pw), np.float32)
    a[r:-r, r:-r] = 1.0
    a = cv2.GaussianBlur(a, (0, 0), r / 2)
    return np.dstack([patch, (255 * a).astype(np.uint8)]), np.array([X0, Y0, X1, Y1], float)


def _patch_items(a: dict, src: str, patch: np.ndarray, first: int) -> list[tuple[Item, np.ndarray]]:
    """Items for everything annotated in photo ``a`` that a patch (its box in the photo) shows,
    boxes in patch pixels, clipped to it. A person loses its head or a quarter of its box to the
    cut: partial (not counted, not a false positive); the patch's own person (``first``) never is."""
    out = []
    for j, p in enumerate(a["people"] + a["objects"]):
        b = np.array(p["box"], float)
        c = np.concatenate([np.maximum(b[:2], patch[:2]), np.minimum(b[2:], patch[2:])])
        if (c[2:] <= c[:2]).any():
            continue
        person = j < len(a["people"])
        lost = 1.0 - np.prod(c[2:] - c[:2]) / np.prod(b[2:] - b[:2])
        cut = p.get("partial", False) or c[1] - b[1] > 0.1 * (b[3] - b[1]) or lost > 0.25
        what = f"{src} (pasted): {p.get('note', p.get('what', 'person'))}"
        item = Item(-1, "person" if person else "object", what, bool(person and j != first and cut))
        out.append((item, c - np.tile(patch[:2], 2)))
    return out


def _objects(rng: np.random.Generator, person_h: float) -> list[tuple[str, np.ndarray]]:
    """Person-sized and smaller things drawn as RGBA: lamp posts, bollards, bags, litter, and
    skimage's rocket, coffee cup and cat cut out with a feathered border."""
    from skimage import data

    out = []
    for _ in range(2):  # lamp post: a pole with a round lamp on top, 1.3-1.8 people tall
        h = int(person_h * rng.uniform(1.3, 1.8))
        w = max(8, int(0.05 * h))
        img = np.zeros((h, 5 * w, 4), np.uint8)
        grey = int(rng.uniform(40, 120))
        cv2.rectangle(img, (2 * w, w), (3 * w, h - 1), (grey, grey, grey, 255), -1)
        cv2.circle(img, (int(2.5 * w), int(1.2 * w)), int(1.2 * w), (230, 230, 200, 255), -1)
        out.append(("lamp post", img))
    for _ in range(3):  # bollard
        h = int(person_h * rng.uniform(0.25, 0.4))
        img = np.zeros((h, h // 3, 4), np.uint8)
        img[..., :3] = rng.uniform(30, 90)
        img[..., 3] = 255
        img[: h // 8, :, :3] = 160
        out.append(("bollard", img))
    for _ in range(2):  # bag: a dark rounded body with a handle
        h = int(person_h * rng.uniform(0.18, 0.3))
        img = np.zeros((h, h, 4), np.uint8)
        col = tuple(int(c) for c in rng.uniform(20, 140, 3)) + (255,)
        cv2.rectangle(img, (h // 8, h // 3), (h - h // 8, h - 1), col, -1)
        cv2.ellipse(img, (h // 2, h // 3), (h // 4, h // 4), 0, 180, 360, col, max(2, h // 14))
        out.append(("bag", img))
    for _ in range(3):  # litter: a crumpled pale blob
        s = int(person_h * rng.uniform(0.06, 0.12))
        img = np.zeros((s, 2 * s, 4), np.uint8)
        t = np.sort(rng.uniform(0, 2 * np.pi, 9))
        r = rng.uniform(0.5, 1.0, 9)
        pts = np.stack([s + 0.95 * s * r * np.cos(t), s / 2 + 0.48 * s * r * np.sin(t)], 1)
        col = tuple(int(c) for c in rng.uniform(170, 255, 3)) + (255,)
        cv2.fillPoly(img, [pts.astype(np.int32)], col)
        out.append(("litter", img))
    # skimage photos: (what, image, crop box, height in people)
    for what, img, box, rel in (
        ("rocket", data.rocket(), (280, 120, 370, 427), 1.2),
        ("coffee cup", data.coffee(), (0, 0, 600, 400), 0.35),
        ("cat", data.chelsea(), (0, 0, 451, 300), 0.5),
    ):
        rgba, _ = _feathered(img, box, 0.0)
        s = rel * person_h / rgba.shape[0]
        out.append((what, cv2.resize(rgba, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)))
    return out


def _camera(k: int, n: int, start_scale: float, end_scale: float, centre: np.ndarray, pan: np.ndarray):
    """Frame ``k``'s view: canvas scale (frame px per canvas px, geometric from start to end) and
    the canvas point at the frame centre (a smooth pan of ``pan`` canvas px per unit view)."""
    u = k / max(n - 1, 1)
    s = start_scale * (end_scale / start_scale) ** u
    c = centre + pan * math.sin(math.pi * u) * (SIZE[0] / s) * 0.12
    return s, c


def _frame_from(pyramid: list[np.ndarray], s: float, c: np.ndarray, size=SIZE) -> np.ndarray:
    """The view at canvas scale ``s`` centred on canvas point ``c``, from the pyramid level that
    leaves a residual scale in (0.5, 1] (bilinear warps of a 10x reduction alias badly)."""
    level = min(len(pyramid) - 1, max(0, int(math.floor(math.log2(1.0 / s)))))
    f = 2.0**level
    r = s * f
    cl = (c + 0.5) / f - 0.5  # canvas -> level pixel coordinates
    w, h = size
    M = np.array([[r, 0.0, (w - 1) / 2 - r * cl[0]], [0.0, r, (h - 1) / 2 - r * cl[1]]])
    return cv2.warpAffine(pyramid[level], M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _paste(frame: np.ndarray, rgba: np.ndarray, x: float, y: float, scale: float) -> None:
    """Alpha-blend ``rgba`` into ``frame`` with its top-left at frame (x, y), ``scale`` frame px
    per patch px (area-resampled first, then a sub-pixel shift)."""
    h, w = rgba.shape[:2]
    tw, th = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    small = cv2.resize(rgba, (tw, th), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    X, Y = int(math.floor(x)), int(math.floor(y))
    M = np.array([[1.0, 0.0, x - X], [0.0, 1.0, y - Y]])
    small = cv2.warpAffine(small, M, (tw + 1, th + 1), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    H, W = frame.shape[:2]
    x0, y0, x1, y1 = max(0, X), max(0, Y), min(W, X + tw + 1), min(H, Y + th + 1)
    if x0 >= x1 or y0 >= y1:
        return
    p = small[y0 - Y : y1 - Y, x0 - X : x1 - X].astype(np.float32)
    a = p[..., 3:] / 255.0
    frame[y0:y1, x0:x1] = (a * p[..., :3] + (1 - a) * frame[y0:y1, x0:x1]).astype(np.uint8)


def _place(rng, taken: list[np.ndarray], size: np.ndarray, lo: np.ndarray, hi: np.ndarray, tries: int = 200):
    """A top-left corner in [lo, hi - size] whose box overlaps none of ``taken`` (grown 5 %)."""
    for _ in range(tries):
        xy = rng.uniform(lo, np.maximum(lo + 1, hi - size))
        b = np.concatenate([xy, xy + size])
        pad = 0.05 * np.concatenate([-size, size])
        if all(b[0] + pad[0] > t[2] or b[2] + pad[2] < t[0] or b[1] + pad[1] > t[3] or b[3] + pad[3] < t[1] for t in taken):
            taken.append(b)
            return xy
    return None


def real_clip(name: str, photos: dict, ann: dict, out: Path, frames: int = 72, seed: int = 0) -> Path:
    """The clip of photo ``name`` (see the module docstring) written into ``out``."""
    from skimage import data

    rng = np.random.default_rng([seed, sum(map(ord, name))])
    a = ann["images"][name]
    whole = [p for p in a["people"] if not p["partial"]]
    base = CANVAS_PERSON / max(p["box"][3] - p["box"][1] for p in whole)
    start_s, end_s = START_PX / CANVAS_PERSON, END_PX / CANVAS_PERSON
    view = np.array(SIZE) / end_s  # canvas extent of the last frame
    pan = rng.choice([-1.0, 1.0], 2) * np.array([1.0, 0.3])
    canvas_wh = (view * 1.45).astype(int)
    W, H = int(canvas_wh[0]), int(canvas_wh[1])
    horizon = int(0.5 * H)
    canvas = np.empty((H, W, 3), np.uint8)
    canvas[:horizon] = _texture(rng, data.brick(), (horizon, W), rng.uniform(0.8, 1.0, 3) * [230, 200, 170], 2.0)
    canvas[horizon:] = _texture(rng, data.gravel(), (H - horizon, W), rng.uniform(0.7, 0.9, 3) * [200, 195, 190], 1.5)

    photo = photos[name]
    ph, pw = photo.shape[:2]
    centre = np.array([W / 2, H / 2])
    # the photo stands on the ground line, its people's centre at the canvas centre
    people_c = np.mean([[(p["box"][0] + p["box"][2]) / 2, (p["box"][1] + p["box"][3]) / 2] for p in whole], 0) * base
    top_left = centre - people_c
    items: list[Item] = []
    sprites: list[Sprite] = [Sprite(np.dstack([photo, np.full((ph, pw), 255, np.uint8)]), top_left, base)]
    for p in a["people"]:
        it = Item(len(items), "person", f"{name}: {p.get('note', 'person')}", p["partial"])
        items.append(it)
        sprites[0].items.append((it, np.array(p["box"], float)))
    for o in a["objects"]:
        it = Item(len(items), "object", f"{name}: {o['what']}")
        items.append(it)
        sprites[0].items.append((it, np.array(o["box"], float)))
    taken = [np.concatenate([top_left, top_left + np.array([pw, ph]) * base])]

    # distractor people from the other photos, on the ground, in the part of the canvas the
    # zoom reveals; two of them pop in mid-clip, one walks (slides) across the view
    lo, hi = centre - view / 2 * 0.95, centre + view / 2 * 0.95
    others = [(n, i) for n in ann["images"] if n != name for i, p in enumerate(ann["images"][n]["people"]) if not p["partial"]]
    k_pop = [frames // 3, (2 * frames) // 3]
    for j, (src, i) in enumerate(others + others[:2]):
        p = ann["images"][src]["people"][i]
        rgba, patch = _feathered(photos[src], p["box"])
        shown = _patch_items(ann["images"][src], src, patch, i)
        scale = CANVAS_PERSON * rng.uniform(0.75, 1.1) / (p["box"][3] - p["box"][1])
        if rng.uniform() < 0.5:  # mirrored
            rgba = rgba[:, ::-1].copy()
            shown = [(it, np.array([rgba.shape[1] - b[2], b[1], rgba.shape[1] - b[0], b[3]])) for it, b in shown]
        sp = Sprite(rgba, np.zeros(2), scale)
        size = sp.size()
        if j < len(k_pop):  # a pop-in: inside the view of its first frame
            s_k, c_k = _camera(k_pop[j], frames, start_s, end_s, centre, pan)
            half = np.array(SIZE) / s_k / 2 * 0.85
            xy = _place(rng, taken, size, c_k - half, c_k + half)
            sp.on = k_pop[j]
        elif j == len(k_pop):  # walks across the lower part of the final view
            xy = _place(rng, taken, size, np.array([lo[0], horizon - size[1] * 0.5]), np.array([centre[0], hi[1]]))
            if xy is not None:  # its whole path is kept free
                taken[-1] = np.array([lo[0], xy[1], hi[0], xy[1] + size[1]])
                sp.velocity = np.array([view[0] * 0.5 / frames, 0.0])
        else:
            xy = _place(rng, taken, size, np.array([lo[0], horizon - size[1] * 0.6]), hi)
        if xy is None:
            continue
        sp.xy = xy
        for it, b in shown:
            it.id = len(items)
            items.append(it)
            sp.items.append((it, b))
        sprites.append(sp)
    for what, rgba in _objects(rng, CANVAS_PERSON):
        sp = Sprite(rgba, np.zeros(2), 1.0)
        xy = _place(rng, taken, sp.size(), np.array([lo[0], horizon - sp.size()[1] * 0.7]), hi)
        if xy is None:
            continue
        sp.xy = xy
        it = Item(len(items), "object", what)
        items.append(it)
        sp.items.append((it, np.array([0, 0, rgba.shape[1], rgba.shape[0]], float)))
        sprites.append(sp)

    # static sprites go into the canvas once; the others are pasted per frame
    fixed = [sp.on == 0 and not sp.velocity.any() for sp in sprites]
    static = [sp for sp, f in zip(sprites, fixed) if f]
    moving = [sp for sp, f in zip(sprites, fixed) if not f]
    for sp in static:
        _paste(canvas, sp.rgba, sp.xy[0], sp.xy[1], sp.scale)
    pyramid = [canvas]
    while min(pyramid[-1].shape[:2]) > 2 * max(SIZE):
        pyramid.append(cv2.pyrDown(pyramid[-1]))

    def render():
        for k in range(frames):
            s, c = _camera(k, frames, start_s, end_s, centre, pan)
            img = _frame_from(pyramid, s, c)
            origin = c - (np.array(SIZE) - 1) / 2 / s  # canvas point at frame pixel (0, 0)
            for sp in moving:
                if sp.on <= k < sp.off:
                    xy = (sp.at(k) - origin) * s
                    _paste(img, sp.rgba, xy[0], xy[1], sp.scale * s)
            for sp in sprites:
                shown = sp.on <= k < sp.off
                for it, b in sp.items:
                    fb = ((sp.at(k) + b.reshape(2, 2) * sp.scale) - origin) * s
                    it.boxes.append([round(float(v), 2) for v in fb.ravel()] if shown else None)
            yield img

    return write_clip(out, name, render(), items)


# -- the synthetic wide shots -------------------------------------------------------------------
SYNTH_HEIGHTS = (55.0, 70.0, 90.0, 115.0, 145.0)  # px: one person at each


def synth_clip(out: Path, frames: int = 72, seed: int = 0, pop_in: int | None = None) -> Path:
    """A static wide shot of five people about ``SYNTH_HEIGHTS`` tall walking in place far from
    the camera (the one at 90 px pops in at ``pop_in``, default a third of the clip), with
    two poles and two bags (box meshes) standing between them; ``SIZE``, 30 fps."""
    import torch

    from glopro_cli.body.lbs import skin
    from glopro_cli.body.model import load_body_model
    from glopro_cli.geometry.camera import Intrinsics
    from glopro_cli.synth.cameras import look_at
    from glopro_cli.synth.motion import generate_person
    from glopro_cli.synth.render import Background, Mesh, Renderer, box_mesh, person_face_colors

    rng = np.random.default_rng(seed)
    model = load_body_model(None)
    w, h = SIZE
    f = 0.9 * w
    K = Intrinsics(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)
    eye = np.array([0.0, 1.6, 0.0])
    T_WC = look_at(eye, np.array([0.0, 1.0, 20.0]))
    T_CW = np.linalg.inv(T_WC)
    pop_in = frames // 3 if pop_in is None else pop_in
    head_y = float((model.J_regressor[15] @ model.v_template)[1])
    order = rng.permutation(len(SYNTH_HEIGHTS))
    xs = np.linspace(-0.8, 0.8, len(SYNTH_HEIGHTS))[order]  # fraction of the half view width
    people, items = [], []
    for x_rel, px in zip(xs, SYNTH_HEIGHTS):
        depth = f * 1.7 / px
        p = generate_person(model, frames, rng, np.zeros(2), home_radius=0.4)
        with torch.inference_mode():
            v = skin(model, p.state(torch.float32)).vertices.numpy().astype(np.float64)
        x = x_rel * (w / 2) * depth / f * 0.9
        v += np.array([x, 0.0, depth]) - p.r_WH[:1] * [1, 0, 1]
        colors = person_face_colors(model.weights, model.v_template, model.faces, head_y, rng)
        on = pop_in if px == 90.0 else 0
        people.append((v, colors, on))
        items.append(Item(len(items), "person", f"synthetic person ~{px:.0f} px" + (f", from frame {on}" if on else "")))
    props = []
    for k, (what, size) in enumerate(
        (("pole", (0.12, 3.5, 0.12)), ("pole", (0.2, 2.6, 0.2)), ("bag", (0.5, 0.4, 0.3)), ("bag", (0.4, 0.6, 0.3)))
    ):
        depth = rng.uniform(12.0, 25.0)
        gap = (xs[k % len(xs)] + xs[(k + 1) % len(xs)]) / 2
        x = gap * (w / 2) * depth / f * 0.9
        col = tuple(rng.uniform(40, 200, 3))
        props.append(box_mesh(np.array([x, 0.0, depth]), np.array(size), float(rng.uniform(0, 3)), col))
        items.append(Item(len(items), "object", what))
    bg = Background(rng)
    # its buildings stand 16-24 m out, among these people: move them 2.5 times as far
    bg.buildings = [Mesh(b.vertices * [2.5, 1.0, 2.5], b.faces, b.face_colors) for b in bg.buildings]
    renderer = Renderer(K, bg)

    def box_of(vw: np.ndarray) -> list:
        pc = vw @ T_CW[:3, :3].T + T_CW[:3, 3]
        uv = K.project(pc)
        return [round(float(c), 2) for c in np.concatenate([uv.min(0), uv.max(0)])]

    def render():
        for k in range(frames):
            meshes = [Mesh(v[k], model.faces, c) for v, c, on in people if k >= on] + props
            for (v, _, on), it in zip(people, items):
                it.boxes.append(box_of(v[k]) if k >= on else None)
            for m, it in zip(props, items[len(people) :]):
                it.boxes.append(box_of(m.vertices))
            yield renderer.render(T_CW, meshes)

    return write_clip(out, "synth_wide", render(), items)


def make_clips(out: Path, frames: int = 72, seed: int = 0, names=("astronaut", "bus", "zidane"), synth: int = 1) -> list[Path]:
    """Every benchmark clip under ``out`` (re-made when missing): one per photo, ``synth`` wide shots."""
    from real_material import check_annotations, load_annotations, load_photos

    photos = load_photos()
    ann = load_annotations()
    check_annotations(photos, ann)
    made = []
    for name in names:
        folder = out / f"{name}_f{frames}_s{seed}"
        if not (folder / "gt.json").is_file():
            real_clip(name, photos, ann, folder, frames, seed)
        made.append(folder)
    for j in range(synth):
        folder = out / f"synth_wide_f{frames}_s{seed + j}"
        if not (folder / "gt.json").is_file():
            synth_clip(folder, frames, seed + j)
        made.append(folder)
    return made
