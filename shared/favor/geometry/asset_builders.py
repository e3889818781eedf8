"""Procedural meshes of the built-in assets, one small function per asset.

Each builder takes the asset's nominal extents ``(sx, sy, sz)`` in metres and
returns one watertight solid of roughly that size, z up, resting on ``z = 0``;
:func:`favor.geometry.assets.asset_mesh` then centres it and fits it to the
exact extents.  Conventions: revolved bodies turn about z; handles stick out
along +x; the front of an appliance (door, keys, slots' lever) faces −y.
Containers are real open vessels (a floor and walls), so things fit inside.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely.geometry as sg
import trimesh

from favor.geometry.asset_parts import (
    cylinder,
    difference,
    ellipsoid,
    extrude,
    front_profile,
    intersection,
    open_box,
    outward,
    revolve,
    rod,
    rounded_slab,
    side_handle,
    side_profile,
    slab,
    union,
    vessel,
)

Builder = Callable[[float, float, float], trimesh.Trimesh]
BUILDERS: dict[str, Builder] = {}


def builder(name: str) -> Callable[[Builder], Builder]:
    def register(fn: Builder) -> Builder:
        BUILDERS[name] = fn
        return fn

    return register


def _taper(r_bottom: float, r_top: float, height: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda z: r_bottom + (r_top - r_bottom) * np.asarray(z) / height


def _bottle_profile(r: float, h: float, shoulder: float, neck_r: float, lip: float) -> list[tuple[float, float]]:
    """Body to ``shoulder``·h, a cosine shoulder into a neck of radius ``neck_r``, a lip at the top."""
    t = np.linspace(0.0, 1.0, 10)
    z_sh = shoulder * h + t * 0.16 * h
    r_sh = neck_r + (r - neck_r) * (0.5 + 0.5 * np.cos(np.pi * t))
    return [
        (0.0, 0.0), (0.92 * r, 0.0), (r, 0.03 * h), *zip(r_sh, z_sh, strict=True),
        (neck_r, (1 - lip) * h), (neck_r * 1.12, (1 - lip) * h), (neck_r * 1.12, h), (0.0, h),
    ]  # fmt: skip


@builder("bottle")
def _bottle(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return revolve(_bottle_profile(sx / 2, sz, 0.6, 0.36 * sx / 2, 0.05))


@builder("wine_bottle")
def _wine_bottle(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return revolve(_bottle_profile(sx / 2, sz, 0.62, 0.38 * sx / 2, 0.03))


@builder("mug")
def _mug(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    r = sy / 2
    body = vessel(lambda z: np.full_like(z, r), sz, wall=0.004, floor=0.006)
    return union(body, side_handle(r, 0.22 * sz, 0.82 * sz, reach=sx - 2 * r, tube=0.006))


@builder("cup")
def _cup(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return vessel(_taper(0.72 * sx / 2, sx / 2, sz), sz, wall=0.003, floor=0.005)


@builder("glass")
def _glass(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return vessel(_taper(0.85 * sx / 2, sx / 2, sz), sz, wall=0.0025, floor=0.012)


@builder("bowl")
def _bowl(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    rt, rb = sx / 2, 0.45 * sx / 2
    return vessel(lambda z: rb + (rt - rb) * np.sqrt(np.asarray(z) / sz), sz, wall=0.004, floor=0.007)


@builder("plate")
def _plate(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R, h = sx / 2, sz
    return revolve([(0, 0), (0.55 * R, 0), (0.58 * R, 0.3 * h), (R, 0.85 * h), (R, h),
                    (0.96 * R, h), (0.6 * R, 0.5 * h), (0, 0.5 * h)])  # fmt: skip


@builder("can")
def _can(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    r, h = sx / 2, sz
    return revolve([(0, 0), (0.82 * r, 0), (r, 0.06 * h), (r, 0.9 * h), (0.86 * r, 0.98 * h), (0.88 * r, h), (0, h)])


@builder("jar")
def _jar(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R, h = sx / 2, sz
    rb = 0.94 * R
    return revolve([(0, 0), (0.85 * rb, 0), (rb, 0.05 * h), (rb, 0.72 * h), (0.86 * rb, 0.8 * h),
                    (0.86 * rb, 0.82 * h), (R, 0.82 * h), (R, h), (0, h)])  # fmt: skip


@builder("box")
def _box(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return open_box(sx, sy, sz, wall=0.006, floor=0.006)


@builder("cereal_box")
def _cereal_box(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return slab((sx, sy, sz))


@builder("milk_carton")
def _milk_carton(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    body = slab((sx, sy, 0.8 * sz))
    gable = side_profile([(-sx / 2, 0.8 * sz), (sx / 2, 0.8 * sz), (0, 0.93 * sz)], sy)
    fin = slab((0.008, sy, 0.08 * sz), z0=0.92 * sz)
    return union(body, gable, fin)


@builder("book")
def _book(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    pages = slab((sx - 0.004, sy - 0.006, sz - 0.004), x=0.002, z0=0.002)
    covers = union(
        slab((sx, sy, 0.0025)), slab((sx, sy, 0.0025), z0=sz - 0.0025), slab((0.003, sy, sz), x=-sx / 2 + 0.0015)
    )
    return union(pages, covers)


@builder("laptop")
def _laptop(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    depth, tb, ts = 0.8 * sy, 0.018, 0.007
    base = slab((sx, depth, tb))
    screen = slab((sx, ts, 0.78 * sy), y=depth / 2 - ts / 2, z0=tb - 0.002)
    hinge = (0.0, depth / 2, tb)
    screen.apply_transform(trimesh.transformations.rotation_matrix(np.radians(-15), (1, 0, 0), hinge))
    return union(base, screen)


@builder("keyboard")
def _keyboard(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return front_profile([(-sy / 2, 0), (sy / 2, 0), (sy / 2, sz), (-sy / 2, 0.55 * sz)], sx)


@builder("phone")
def _phone(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return rounded_slab(sx, sy, sz, 0.009)


@builder("remote")
def _remote(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    body = rounded_slab(sx, sy, 0.8 * sz, 0.015)
    buttons = [cylinder(0.005, 0.25 * sz, x=dx, y=y, z0=0.75 * sz, sections=16)
               for y in np.linspace(-0.3 * sy, 0.3 * sy, 4) for dx in (-0.25 * sx, 0.25 * sx)]  # fmt: skip
    return union(body, *buttons)


@builder("microwave")
def _microwave(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    body = slab((sx, sy - 0.03, sz), y=0.015)
    handle = slab((0.025, 0.035, 0.6 * sz), x=0.3 * sx, y=-sy / 2 + 0.0175, z0=0.2 * sz)
    return union(body, handle)


@builder("toaster")
def _toaster(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    body = rounded_slab(sx, sy - 0.012, sz, 0.03, y=0.006)
    slots = [slab((0.6 * sx, 0.028, 0.5 * sz), y=y, z0=0.55 * sz) for y in (-0.22 * sy, 0.22 * sy)]
    lever = slab((0.03, 0.02, 0.02), x=0.3 * sx, y=-sy / 2 + 0.01, z0=0.6 * sz)
    return union(difference(body, *slots), lever)


@builder("kettle")
def _kettle(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    rb, h = sy / 2, 0.93 * sz
    body = revolve([(0, 0), (rb, 0), (rb, 0.05 * h), (0.93 * rb, 0.6 * h), (0.68 * rb, 0.9 * h),
                    (0.45 * rb, h), (0, h)])  # fmt: skip
    knob = ellipsoid(0.18 * rb, 0.18 * rb, 0.07 * sz, z=h)
    spout = rod((-0.5 * rb, 0, 0.3 * h), (-sx / 2 + 0.012, 0, 0.8 * h), 0.013)
    handle = side_handle(0.55 * rb, 0.35 * h, 0.9 * h, reach=sx / 2 - 0.55 * rb, tube=0.01)
    return union(body, knob, spout, handle)


@builder("pot")
def _pot(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R = sy / 2
    body = vessel(lambda z: np.full_like(z, R), sz, wall=0.004, floor=0.006)
    reach = sx / 2 - R
    handles = [
        slab((reach + 0.003, 0.05, 0.014), x=s * (R - 0.003 + (reach + 0.003) / 2), z0=0.78 * sz) for s in (1, -1)
    ]
    return union(body, *handles)


@builder("pan")
def _pan(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    rt = sy / 2
    outer = _taper(0.78 * rt, rt, sz)
    body = vessel(outer, sz, wall=0.004, floor=0.005)
    tube, zh = 0.009, 0.55 * sz
    x0 = float(outer(np.asarray(zh + tube))) - 0.003
    return union(body, rod((x0, 0, zh), (sx - rt, 0, zh + 0.3 * tube), tube))


@builder("cutting_board")
def _cutting_board(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    board = rounded_slab(sx, sy, sz, 0.02)
    return difference(board, cylinder(0.012, 2 * sz, x=sx / 2 - 0.035, z0=-sz / 2, sections=24))


@builder("tray")
def _tray(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return open_box(sx, sy, sz, wall=0.006, floor=0.005, corner=0.02)


@builder("basket")
def _basket(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return open_box(sx, sy, sz, wall=0.008, floor=0.008, corner=0.03)


@builder("caddy")
def _caddy(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    tub = open_box(sx, sy, 0.5 * sz, wall=0.006, floor=0.006, corner=0.01)
    divider = difference(slab((0.008, sy - 0.006, sz)), slab((0.02, 0.45 * sy, 0.12 * sz), z0=0.78 * sz))
    return union(tub, divider)


@builder("rack")
def _rack(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    t, p = 0.012, 0.015
    boards = [slab((sx, sy, t), z0=z) for z in (0.0, (sz - t) / 2, sz - t)]
    posts = [
        slab((p, p, sz), x=x, y=y) for x in (-sx / 2 + p / 2, sx / 2 - p / 2) for y in (-sy / 2 + p / 2, sy / 2 - p / 2)
    ]
    return union(*boards, *posts)


@builder("shelf")
def _shelf(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    t = 0.018
    sides = [slab((t, sy, sz), x=s * (sx / 2 - t / 2)) for s in (1, -1)]
    back = slab((sx, 0.008, sz), y=sy / 2 - 0.004)
    boards = [slab((sx - 2 * t + 0.004, sy, t), z0=z) for z in (0.0, sz / 2 - t / 2, sz - t)]
    return union(*sides, back, *boards)


Box = tuple[tuple[float, float, float], tuple[float, float, float]]
"""A box: (centre of its bottom face, extents), metres."""


def drawer_unit_layout(sx: float, sy: float, sz: float) -> dict[str, list[Box]]:
    """The drawer unit's boxes, front at -y: a carcass (two sides, a back, four boards) and three
    open-topped drawers pulled out in a staircase (the bottom one furthest), so each drawer's front
    strip is open from above.

    ``"carcass"``: its boards and panels; ``"drawers"``: each drawer's floor and four walls, bottom
    drawer first, five boxes each (the bottom drawer's floor down to z = 0, so it rests on the table);
    ``"open"``: bottom drawer first, the box over each drawer's floor that nothing covers — from the
    inside of its front wall to the front of the drawer (or board) above, wall to wall, floor to
    rim: where things can be put *in* the drawer.
    """
    t, wall = 0.012, 0.006
    carcass_depth = 0.46 * sy
    pulls = (sy - carcass_depth, 2 * (sy - carcass_depth) / 3, (sy - carcass_depth) / 3)
    depth = sy - carcass_depth + 0.01  # the bottom drawer still 1 cm inside the carcass
    y_front = sy / 2 - carcass_depth
    pitch = (sz - t) / 3
    carcass: list[Box] = [
        ((s * (sx / 2 - t / 2), y_front + carcass_depth / 2, 0.0), (t, carcass_depth, sz)) for s in (-1, 1)
    ]
    carcass.append(((0.0, sy / 2 - t / 2, 0.0), (sx, t, sz)))
    carcass += [((0.0, y_front + carcass_depth / 2, k * pitch), (sx, carcass_depth, t)) for k in range(4)]
    drawers: list[Box] = []
    open_parts: list[Box] = []
    width = sx - 2 * t - 0.004
    for k, pull in enumerate(pulls):
        z0 = k * pitch + t - 0.001  # resting on the board below (1 mm into it, so the solid is one piece)
        h = pitch - t - 0.006
        front = y_front - pull
        cy = front + depth / 2
        floor0 = 0.0 if k == 0 else z0  # the bottom drawer's floor reaches down to the table, like a plinth
        drawers += [
            ((0.0, cy, floor0), (width, depth, z0 + wall - floor0)),
            ((0.0, front + wall / 2, z0), (width, wall, h)),
            ((0.0, front + depth - wall / 2, z0), (width, wall, h)),
            *[((s * (width / 2 - wall / 2), cy, z0), (wall, depth, h)) for s in (-1, 1)],
        ]
        above = y_front - pulls[k + 1] if k + 1 < len(pulls) else y_front
        y0 = front + wall
        open_parts.append(((0.0, (y0 + above) / 2, z0 + wall), (width - 2 * wall, above - y0, h - wall)))
    return {"carcass": carcass, "drawers": drawers, "open": open_parts}


@builder("drawer_unit")
def _drawer_unit(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    layout = drawer_unit_layout(sx, sy, sz)
    return union(*[slab(e, x=c[0], y=c[1], z0=c[2]) for c, e in layout["carcass"] + layout["drawers"]])


@builder("vase")
def _vase(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R = sx / 2

    def outer(z: np.ndarray) -> np.ndarray:
        t = np.asarray(z) / sz
        belly = 0.55 + 0.45 * np.sin(np.pi * np.clip(t / 0.8, 0, 1))
        return R * (belly + 0.12 * np.clip((t - 0.8) / 0.2, 0, 1) ** 2)

    return vessel(outer, sz, wall=0.004, floor=0.008, n=24)


@builder("lamp")
def _lamp(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    base = cylinder(0.42 * sx, 0.05 * sz)
    pole = cylinder(0.008, 0.62 * sz, z0=0.03 * sz, sections=16)
    shade = revolve([(0, 0.6 * sz), (sx / 2, 0.6 * sz), (0.3 * sx, sz), (0, sz)])
    return union(base, pole, shade)


def _fruit_profile(R: float, h: float, dimple: float) -> list[tuple[float, float]]:
    th = np.linspace(0.0, np.pi, 24)
    r = R * np.sin(th) * (1 + 0.06 * np.cos(th))
    z = h / 2 * (1 - np.cos(th)) + dimple * h * (np.exp(-((th / 0.4) ** 2)) - np.exp(-(((np.pi - th) / 0.4) ** 2)))
    r[0] = r[-1] = 0.0
    return list(zip(r, z, strict=True))


@builder("apple")
def _apple(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    body = revolve(_fruit_profile(sx / 2, 0.93 * sz, 0.08))
    return union(body, rod((0, 0, 0.8 * sz), (0.004, 0, sz), 0.003, sections=8))


@builder("orange")
def _orange(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return revolve(_fruit_profile(sx / 2, sz, 0.02))


@builder("banana")
def _banana(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    a, sweep = sz / 2, np.radians(100)
    R = (sx - sz) / (2 * np.sin(sweep / 2))  # chord between the end caps' centres
    phi = np.linspace(0, 2 * np.pi, 17)[:-1]
    circle = np.stack([R + a * np.cos(phi), a + a * np.sin(phi)], axis=1)
    arc = trimesh.creation.revolve(np.vstack([circle, circle[:1]]), angle=sweep, cap=True, sections=20)
    ends = [ellipsoid(a, a, a, R * np.cos(t), R * np.sin(t), a) for t in (0.0, sweep)]
    mesh = union(outward(arc), *ends)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2 - sweep / 2, (0, 0, 1)))
    return mesh


@builder("bread")
def _bread(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    unit = np.asarray(sg.Point(0, 0).buffer(1.0, quad_segs=12).exterior.coords)
    dome = sg.Polygon(unit * [sy / 2, 0.5 * sz] + [0, 0.5 * sz])
    loaf = sg.box(-sy / 2, 0, sy / 2, 0.5 * sz).union(dome).intersection(sg.box(-sy, 0, sy, sz))
    return front_profile(list(loaf.exterior.coords), sx)


def _utensil_handle(sx: float, sz: float, width: float, x_join: float, z_join: float) -> trimesh.Trimesh:
    """A handle rising from the table at −x to ``(x_join, z_join)`` where it meets the head."""
    return side_profile([(-sx / 2, 0.0), (-sx / 2, 0.3 * sz), (x_join, z_join), (x_join, z_join - 0.3 * sz)], width)


@builder("spoon")
def _spoon(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    rx, rz = 0.2 * sx, 0.9 * sz
    bowl = intersection(ellipsoid(rx, sy / 2, rz, x=sx / 2 - rx, z=rz), slab((2 * rx, sy, rz), x=sx / 2 - rx))
    return union(bowl, _utensil_handle(sx, sz, 0.25 * sy, sx / 2 - 1.6 * rx, rz))


@builder("fork")
def _fork(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    th, x_head = 0.25 * sz, sx / 2 - 0.35 * sx
    head = slab((0.12 * sx, sy, th), x=x_head + 0.06 * sx)
    tines = [slab((0.24 * sx, 0.14 * sy, th), x=sx / 2 - 0.12 * sx, y=y) for y in np.linspace(-0.43, 0.43, 4) * sy]
    # tines flat on the table, the handle rising towards its end
    xj = x_head + 0.02
    handle = side_profile([(xj, 0.0), (xj, th), (-sx / 2, sz), (-sx / 2, 0.7 * sz)], 0.35 * sy)
    return union(head, *tines, handle)


@builder("knife")
def _knife(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    xh = -sx / 2 + 0.42 * sx
    handle = rounded_slab(0.42 * sx, 0.8 * sy, sz, 0.006, x=-sx / 2 + 0.21 * sx, y=-0.1 * sy)
    blade = sg.Polygon(
        [(xh - 0.01, -0.45 * sy), (sx / 2 - 0.03, -0.45 * sy), (sx / 2, 0.1 * sy), (xh - 0.01, 0.5 * sy)]
    )
    return union(handle, extrude(blade, 0.002, z0=sz / 2 - 0.001))


@builder("teapot")
def _teapot(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R, hb = sy / 2, 0.88 * sz
    zs = np.linspace(0.05, 0.95, 12) * hb
    rs = R * np.sqrt(1 - ((zs - 0.45 * hb) / (0.55 * hb)) ** 2)
    body = revolve([(0, 0), (0.62 * R, 0), *zip(rs, zs, strict=True), (0.3 * R, hb), (0, hb)])
    knob = ellipsoid(0.15 * R, 0.15 * R, sz - hb, z=hb)
    spout = rod((-0.5 * R, 0, 0.3 * hb), (-sx / 2 + 0.012, 0, 0.85 * hb), 0.011)
    handle = side_handle(0.7 * R, 0.25 * hb, 0.8 * hb, reach=sx / 2 - 0.7 * R, tube=0.008)
    return union(body, knob, spout, handle)


@builder("sponge")
def _sponge(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return rounded_slab(sx, sy, sz, 0.008)


@builder("stapler")
def _stapler(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    base = rounded_slab(sx, sy, 0.3 * sz, 0.01)
    arm = front_profile(
        [(-sy / 2 + 0.004, 0.25 * sz), (sy / 2, 0.25 * sz), (sy / 2, 0.75 * sz), (-sy / 2 + 0.004, sz)], 0.85 * sx
    )
    return union(base, arm)


@builder("mouse")
def _mouse(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    return intersection(ellipsoid(sx / 2, sy / 2, sz), slab((sx, sy, sz)))


@builder("monitor")
def _monitor(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    stand = slab((0.45 * sx, sy, 0.04 * sz))
    neck = slab((0.1 * sx, 0.12 * sy, 0.45 * sz), y=0.15 * sy, z0=0.03 * sz)
    screen = slab((sx, 0.12 * sy, 0.75 * sz), y=0.05 * sy, z0=0.25 * sz)
    return union(stand, neck, screen)


@builder("plant_pot")
def _plant_pot(sx: float, sy: float, sz: float) -> trimesh.Trimesh:
    R = sx / 2
    body = _taper(0.7 * R, 0.92 * R, 0.85 * sz)
    return vessel(lambda z: np.where(np.asarray(z) < 0.85 * sz, body(z), R), sz, wall=0.006, floor=0.01, n=24)
