"""Procedurally generated object meshes (metres): what the viewpoint encoder trains on and the benchmark tests on.

:func:`random_part` glues 2-4 random primitives (boxes, cylinders, cones, capsules, spheres, convex
hulls of random points), each randomly scaled, rotated and placed, into one mesh of 5-20 cm.
Meshes are unions of overlapping closed shells (no boolean operation): rendering and ICP only see
their outer surface. The benchmark's *unseen* set comes from :func:`unseen_parts`: shapes built
differently (a mug, an L-bracket, a T-pipe, a wedge, a pierced plate) that no training seed draws.
"""

from __future__ import annotations

import numpy as np


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly (a normalised Gaussian quaternion)."""
    return _rotation(rng)


def _primitive(rng: np.random.Generator):
    import trimesh

    kind = rng.choice(["box", "cylinder", "cone", "capsule", "sphere", "hull"], p=[0.3, 0.2, 0.1, 0.15, 0.05, 0.2])
    s = rng.uniform(0.3, 1.0, 3)
    if kind == "box":
        m = trimesh.creation.box(extents=s)
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=s[0] / 2, height=s[2], sections=int(rng.integers(6, 24)))
    elif kind == "cone":
        m = trimesh.creation.cone(radius=s[0] / 2, height=s[2], sections=int(rng.integers(6, 24)))
    elif kind == "capsule":
        m = trimesh.creation.capsule(radius=s[0] / 3, height=s[2], count=[12, 12])
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=s[0] / 2)
    else:
        m = trimesh.convex.convex_hull(rng.standard_normal((12, 3)) * s / 2)
    m.apply_transform(_transform(_rotation(rng), np.zeros(3)))
    return m


def _transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def random_part(seed: int, size_range: tuple[float, float] = (0.05, 0.2)):
    """A random rigid part (a trimesh), its largest extent drawn from ``size_range`` metres, centred."""
    import trimesh

    rng = np.random.default_rng(seed)
    parts = []
    for i in range(int(rng.integers(2, 5))):
        m = _primitive(rng)
        if i:
            m.apply_translation(rng.uniform(-0.45, 0.45, 3))
        parts.append(m)
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_translation(-(mesh.bounds[0] + mesh.bounds[1]) / 2)
    mesh.apply_scale(rng.uniform(*size_range) / float(np.max(mesh.extents)))
    return mesh


def unseen_parts() -> dict:
    """Hand-built parts unlike the training generator's (name -> (trimesh, symmetric)), 6-15 cm."""
    import trimesh
    from trimesh.creation import annulus, box, cylinder

    def at(m, t=(0, 0, 0), R=None):
        m = m.copy()
        m.apply_transform(_transform(np.eye(3) if R is None else R, np.asarray(t, float)))
        return m

    ry = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]
    rx = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]
    mug = trimesh.util.concatenate([annulus(0.032, 0.04, 0.09, sections=32),
                                    at(cylinder(0.033, 0.006, sections=32), (0, 0, -0.042)),
                                    at(box((0.035, 0.012, 0.04)), (0.055, 0, 0.012))])
    bracket = trimesh.util.concatenate([box((0.12, 0.04, 0.008)), at(box((0.008, 0.04, 0.07)), (-0.056, 0, 0.031)),
                                        at(box((0.03, 0.008, 0.03)), (-0.03, 0.016, 0.02))])
    tpipe = trimesh.util.concatenate([at(cylinder(0.015, 0.12, sections=20), R=ry),
                                      at(cylinder(0.012, 0.06, sections=20), (0, 0, 0.03)),
                                      at(cylinder(0.02, 0.012, sections=20), (0.06, 0, 0), R=ry)])
    wedge = trimesh.convex.convex_hull(np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.06, 0], [0.1, 0.06, 0],
                                                 [0, 0, 0.05], [0, 0.06, 0.05], [0.03, 0, 0.05]], float))
    plate = trimesh.util.concatenate([box((0.1, 0.07, 0.01)),
                                      at(cylinder(0.012, 0.03, sections=16), (0.03, 0.02, 0.01)),
                                      at(box((0.02, 0.07, 0.025)), (-0.04, 0, 0.0175))])
    can = cylinder(0.03, 0.1, sections=32)
    cube = box((0.05, 0.05, 0.05))
    del rx
    out = {"mug": (mug, False), "bracket": (bracket, False), "tpipe": (tpipe, False), "wedge": (wedge, False),
           "plate": (plate, False), "can": (can, True), "cube": (cube, True)}
    for m, _ in out.values():
        m.apply_translation(-(m.bounds[0] + m.bounds[1]) / 2)
    return out
