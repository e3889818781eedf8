"""Walking routes on the floor around the footprints of whatever stands on it.

A walk between two standing spots used to be a straight line, so an avatar starting behind a
table walked through it.  Here the floor is a plane with obstacles: every object whose bottom is on
the floor (the table, furniture, a bin) casts its footprint, the convex hull of its mesh seen from
above.  A walk keeps its pelvis line

- out of every footprint grown by :attr:`RouteConfig.near_m` (the straight walk along a table edge
  that the standing spots need stays allowed: the clearance detour of :mod:`favor.motion.walk`
  bends it off the edge), and
- when that straight line is blocked, on a route through the free floor outside every footprint
  grown by :attr:`RouteConfig.inflate_m` (body radius + 5 cm clearance): a visibility graph over the
  grown footprints' corners (shapely), its shortest path (scipy's Dijkstra), entered from and left
  to the two spots by the shortest escape that keeps out of the ``near_m`` zone.

The result is the list of waypoints between the two spots (none when the straight walk is clear);
the synthesizer stands the avatar at each, facing along its route, and walks the legs between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, MultiPoint, Point, Polygon
from shapely.ops import unary_union

from favor.errors import FavorError
from favor.motion.config import RouteConfig
from favor.schemas.scene import Scene


@dataclass(frozen=True)
class Floor:
    """The blocked floor of one scene: footprints grown for the two zones (shapely polygons, z-up world xy)."""

    near: shapely.Geometry | None
    """Footprints grown by ``near_m``: no pelvis line enters them."""
    zone: shapely.Geometry | None
    """Footprints grown by ``inflate_m``, merged where they overlap: what a route goes round."""
    route: list[Polygon]
    """The pieces of :attr:`zone` (their corners are the route's graph nodes)."""

    @classmethod
    def of(cls, scene: Scene, config: RouteConfig | None = None) -> Floor:
        from favor.geometry.primitives import world_aabb, world_mesh

        cfg = config or RouteConfig()
        prints: list[Polygon] = []
        for obj in scene.objects:
            if float(world_aabb(obj)[0, 2]) > cfg.floor_contact_m:  # on a table, not on the floor: no mesh needed
                continue
            verts = np.asarray(world_mesh(obj).vertices)
            if len(verts) == 0:
                continue
            hull = MultiPoint([tuple(p) for p in verts[:, :2]]).convex_hull
            if isinstance(hull, Polygon) and hull.area > 0:
                simple = hull.simplify(cfg.simplify_m)
                prints.append(simple if isinstance(simple, Polygon) and simple.contains(hull.centroid) else hull)
        if not prints:
            return cls(None, None, [])
        # mitred corners: a rectangular table grows into a rectangle, so a route round it turns at 2 corners
        near = unary_union([p.buffer(cfg.near_m, join_style="mitre") for p in prints])
        grown = unary_union([p.buffer(cfg.inflate_m, join_style="mitre") for p in prints])
        route = [g for g in getattr(grown, "geoms", [grown]) if isinstance(g, Polygon)]
        shapely.prepare(near)
        return cls(near, grown, route)


def _blocked(line: LineString, zone: shapely.Geometry | None) -> bool:
    """Whether ``line`` runs through the inside of ``zone`` (touching its boundary is allowed)."""
    if zone is None:
        return False
    inter = line.intersection(zone)
    return bool(inter.length > 1e-6)


def _escape(p: np.ndarray, route: list[Polygon], near: shapely.Geometry | None) -> np.ndarray:
    """The nearest point outside the ``route`` polygons reachable from ``p`` without entering ``near``."""
    pt = Point(p)
    inside = [poly for poly in route if poly.contains(pt)]
    if not inside:
        return p
    ring = inside[0].exterior
    # candidates round the grown footprint's boundary, nearest first: the first whose straight line from p
    # stays out of the near zone is the way out
    n = max(16, int(ring.length / 0.05))
    candidates = np.array(
        [ring.interpolate(t, normalized=True).coords[0] for t in np.linspace(0, 1, n, endpoint=False)]
    )
    order = np.argsort(np.linalg.norm(candidates - p, axis=1))
    for k in order:
        q = candidates[k]
        if not _blocked(LineString([p, q]), near):
            away = q - p
            step = away / max(float(np.linalg.norm(away)), 1e-9) * 0.01  # just outside the zone
            return q + step
    raise FavorError("unreachable", f"the avatar cannot leave the spot at ({p[0]:.2f}, {p[1]:.2f}) m: boxed in", 422)


def plan_route(start_xy: np.ndarray, goal_xy: np.ndarray, floor: Floor) -> list[np.ndarray]:
    """Waypoints ``[(2,), …]`` strictly between ``start_xy`` and ``goal_xy`` (pelvis positions, metres).

    Empty when the straight walk keeps out of the near zone.

    Raises:
        FavorError: ``unreachable`` (422) when no route joins the two spots.
    """
    a = np.asarray(start_xy, dtype=np.float64)[:2]
    b = np.asarray(goal_xy, dtype=np.float64)[:2]
    near = _without_ends(floor.near, a, b)
    if not _blocked(LineString([a, b]), near) or float(np.linalg.norm(b - a)) < 1e-3:
        return []
    ea, eb = _escape(a, floor.route, near), _escape(b, floor.route, near)
    corners = [np.asarray(c) for poly in floor.route for c in _outset(poly).exterior.coords[:-1]]
    nodes = [ea, eb, *corners]
    n = len(nodes)
    rows, cols, weights = [], [], []
    for i in range(n):
        for j in range(i + 1, n):
            if not _blocked(LineString([nodes[i], nodes[j]]), floor.zone):
                d = float(np.linalg.norm(nodes[i] - nodes[j]))
                rows += [i, j]
                cols += [j, i]
                weights += [d, d]
    graph = csr_matrix((weights, (rows, cols)), shape=(n, n))
    dist, pred = dijkstra(graph, indices=0, return_predecessors=True)
    if not math.isfinite(float(dist[1])):
        raise FavorError(
            "unreachable",
            f"no walking route from ({a[0]:.2f}, {a[1]:.2f}) to ({b[0]:.2f}, {b[1]:.2f}) m around the furniture",
            422,
        )
    path = [1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    points = [nodes[k] for k in reversed(path)]
    # an escape point that the next corner can be walked to from the spot itself is no stop of its own
    if len(points) > 1 and not _blocked(LineString([a, points[1]]), near):
        points = points[1:]
    if len(points) > 1 and not _blocked(LineString([points[-2], b]), near):
        points = points[:-1]
    out = [p for p in points if float(np.linalg.norm(p - a)) > 1e-3 and float(np.linalg.norm(p - b)) > 1e-3]
    return _dedupe(out)


def _without_ends(zone: shapely.Geometry | None, *ends: np.ndarray) -> shapely.Geometry | None:
    """``zone`` less a disc round each end that lies in it: a spot already that near may step out of it."""
    if zone is None:
        return None
    holes = []
    for p in ends:
        pt = Point(p)
        if zone.contains(pt):
            holes.append(pt.buffer(zone.boundary.distance(pt) + 0.02))
    return zone.difference(unary_union(holes)) if holes else zone


def _outset(poly: Polygon) -> Polygon:
    """The polygon grown by a millimetre: its corners lie just outside it, so edges along it are free."""
    grown = poly.buffer(0.001, join_style="mitre")
    return grown if isinstance(grown, Polygon) else poly


def _dedupe(points: list[np.ndarray]) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for p in points:
        if not out or float(np.linalg.norm(p - out[-1])) > 0.02:
            out.append(p)
    return out


def route_yaws(start_xy: np.ndarray, waypoints: list[np.ndarray], goal_xy: np.ndarray) -> list[float]:
    """Facing (radians about z, 0 = +x) at each waypoint: halfway between its arriving and leaving headings."""
    pts = [np.asarray(start_xy)[:2], *waypoints, np.asarray(goal_xy)[:2]]
    yaws = []
    for k in range(1, len(pts) - 1):
        d_in, d_out = pts[k] - pts[k - 1], pts[k + 1] - pts[k]
        h = d_in / max(float(np.linalg.norm(d_in)), 1e-9) + d_out / max(float(np.linalg.norm(d_out)), 1e-9)
        if float(np.linalg.norm(h)) < 1e-6:
            h = d_out
        yaws.append(math.atan2(float(h[1]), float(h[0])))
    return yaws
