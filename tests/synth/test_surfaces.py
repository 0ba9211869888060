"""Point-to-surface distances against a float64 brute force over dense surface samples, and
against the ray caster: a point a ray hits lies on the object the ray caster names."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.synth.raycast import cast
from pipeline.synth.scene_graph import Scene, SceneObject, generate_scene
from pipeline.synth.surfaces import ROOM, nearest_surface, object_distance, room_distance


def _object(shape: str, size: tuple[float, float, float], yaw: float = 0.0) -> SceneObject:
    return SceneObject(id=0, label="box", color="red", rgb=(200, 40, 40), shape=shape,
                       center=(1.0, 2.0, 0.5), size=size, yaw=yaw, on_top_of=None)


def _surface_samples(obj: SceneObject, n: int = 160) -> np.ndarray:
    """Dense points on the closed surface, built from the shape's own parametrisation."""
    g = np.linspace(-0.5, 0.5, n)
    a, b = np.meshgrid(g, g)
    a, b = a.ravel(), b.ravel()
    size = np.asarray(obj.size)
    if obj.shape == "box":
        faces = []
        for axis in range(3):
            for sign in (-0.5, 0.5):
                face = np.zeros((len(a), 3))
                others = [k for k in range(3) if k != axis]
                face[:, axis] = sign
                face[:, others[0]], face[:, others[1]] = a, b
                faces.append(face * size)
        local = np.concatenate(faces)
        c, s = np.cos(obj.yaw), np.sin(obj.yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        return local @ rot.T + obj.center
    if obj.shape == "cylinder":
        r, h = size[0] / 2, size[2]
        angle = (a + 0.5) * 2 * np.pi
        side = np.stack([r * np.cos(angle), r * np.sin(angle), b * h], axis=1)
        radius = (b + 0.5) * r
        caps = [np.stack([radius * np.cos(angle), radius * np.sin(angle),
                          np.full_like(a, z)], axis=1) for z in (-h / 2, h / 2)]
        return np.concatenate([side, *caps]) + obj.center
    theta, phi = (a + 0.5) * np.pi, (b + 0.5) * 2 * np.pi
    unit = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    return unit * size[0] / 2 + obj.center


@pytest.mark.parametrize("obj", [
    _object("box", (0.8, 0.4, 0.6), yaw=0.7),
    _object("cylinder", (0.3, 0.3, 0.5)),
    _object("sphere", (0.4, 0.4, 0.4)),
], ids=["box", "cylinder", "sphere"])
def test_distance_matches_the_nearest_of_dense_surface_samples(obj):
    rng = np.random.default_rng(0)
    points = np.asarray(obj.center) + rng.uniform(-0.8, 0.8, size=(300, 3))  # inside and out
    samples = _surface_samples(obj)
    brute = np.sqrt(((points[:, None, :] - samples[None]) ** 2).sum(-1)).min(axis=1)
    spacing = max(obj.size) / 160 * np.pi  # the samples' largest gap along a surface
    np.testing.assert_allclose(object_distance(obj, points), brute, atol=spacing)


def test_room_distance_is_the_nearest_plane():
    scene = Scene("s", (4.0, 5.0, 3.0), ())
    points = np.array([[0.2, 2.5, 1.5], [2.0, 4.9, 1.0], [2.0, 2.5, 2.6], [2.0, 2.5, 1.5]])
    np.testing.assert_allclose(room_distance(scene, points), [0.2, 0.1, 0.4, 1.5])


def test_points_the_ray_caster_hits_lie_on_the_object_it_names():
    scene = generate_scene("s", np.random.default_rng(3), (4.0, 6.0), (2.6, 3.0), (6, 8), 0.6)
    rng = np.random.default_rng(1)
    origin = np.array([scene.room[0] / 2, scene.room[1] / 2, 1.7])
    dirs = rng.normal(size=(4000, 3))
    dirs[:, 2] = -np.abs(dirs[:, 2])  # down, towards the objects
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t, _, index = cast(scene, origin, dirs)
    owner, distance = nearest_surface(scene, origin + t[:, None] * dirs)
    assert (index >= 0).sum() > 200  # the rays meet objects, not only the room
    assert distance.max() < 1e-6
    agree = (owner == index) | ((owner == ROOM) & (index == ROOM))
    # a hit on an edge shared by two surfaces (an object on the floor) may name either one
    assert agree.mean() > 0.99
