"""console.meshes: the light copies of the URDF's meshes keep a mesh's shape, look and orientation within
the clustering cell, with at most MAX_FACES triangles (issue 10 §2: what every viser client is sent)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from console.meshes import MAX_FACES, cluster_vertices, lighten, lighten_scene

if TYPE_CHECKING:
    import trimesh


def _sphere(subdivisions: int = 6) -> trimesh.Trimesh:
    import trimesh  # Why here: 1-2 s of import, paid by these tests, not by every collection

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.1)
    m.visual.face_colors = (10, 120, 200, 255)
    return m


def test_a_fine_mesh_is_reduced_to_the_cap_and_keeps_its_shape_and_colour():
    fine = _sphere()  # 81,920 triangles
    light = lighten(fine)
    assert len(fine.faces) > 20 * MAX_FACES >= len(light.faces) > MAX_FACES / 8
    r = np.linalg.norm(light.vertices, axis=1)
    assert np.all(np.abs(r - 0.1) < 0.01)  # every vertex still on the sphere, within a few cells
    assert np.allclose(light.bounds, fine.bounds, atol=0.01)
    # faces point the same way as the source's (outward; clustering may flip a rare sliver) and cover it
    outward = np.einsum("ij,ij->i", light.face_normals, light.triangles_center) > 0
    assert outward.mean() > 0.99
    assert abs(light.area / fine.area - 1) < 0.02
    assert tuple(light.visual.main_color) == (10, 120, 200, 255)


def test_a_small_mesh_is_left_as_it_is():
    small = _sphere(subdivisions=2)  # 320 triangles
    assert lighten(small) is small


def test_clustering_merges_vertices_within_a_cell_and_drops_collapsed_faces():
    v = np.array([[0, 0, 0], [0.0004, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]])
    lv, lf = cluster_vertices(v, f, cell=0.001)
    assert len(lv) == 3 and len(lf) == 1  # 0 and 1 merge; face 0 collapses; faces 1 and 2 coincide
    assert np.allclose(sorted(map(tuple, lv[lf[0]])), sorted([(0.0002, 0, 0), (1, 0, 0), (0, 1, 0)]))


def test_a_scene_is_lightened_in_place():
    import trimesh

    scene = trimesh.Scene({"fine": _sphere(), "small": _sphere(2)})
    before, after = lighten_scene(scene)
    assert before == 81_920 + 320 and after == sum(len(g.faces) for g in scene.geometry.values()) < before
    assert all(len(g.faces) <= MAX_FACES for g in scene.geometry.values())
