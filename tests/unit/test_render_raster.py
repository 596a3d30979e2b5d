"""Rasteriser, interpolation, antialiasing and camera: against ray casting and slow loop references."""

import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from avatar.render import camera
from avatar.render.antialias import antialias, edge_opposites
from avatar.render.mesh import render_mesh, shade_lambert, vertex_normals
from avatar.render.raster import interpolate, rasterize


# ---------------------------------------------------------------- helpers


def _view(eye, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), H=96, W=96, f=90.0):
    w2c = camera.look_at(torch.tensor(eye, dtype=torch.float64), target, up)
    K = camera.intrinsics(f, f, W / 2, H / 2, dtype=torch.float64)
    return w2c, K


def _raycast(mesh: trimesh.Trimesh, w2c: torch.Tensor, K: torch.Tensor, H: int, W: int):
    """Independent reference: first hit of the ray through every OpenCV pixel centre (u, v) = (j, i),
    direction K^-1 (u, v, 1) -> (face id, camera z)."""
    R = w2c[:3, :3].numpy()
    t = w2c[:3, 3].numpy()
    origin = -R.T @ t
    jj, ii = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pix = np.stack([jj, ii, np.ones_like(jj)], -1).reshape(-1, 3)
    d_cam = pix @ np.linalg.inv(K.numpy()).T
    d_world = d_cam @ R  # R^T d per row
    origins = np.broadcast_to(origin, d_world.shape).copy()
    tri, ray, loc = RayMeshIntersector(mesh).intersects_id(
        origins, d_world, multiple_hits=False, return_locations=True
    )
    fid = np.full(H * W, -1, dtype=np.int64)
    depth = np.zeros(H * W)
    fid[ray] = tri
    depth[ray] = (loc @ R.T + t)[:, 2]
    return fid.reshape(H, W), depth.reshape(H, W)


def _rotation(seed):
    q = np.random.default_rng(seed).normal(size=4)
    return trimesh.transformations.quaternion_matrix(q / np.linalg.norm(q))


def _scene(name):
    if name == "icosphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    if name == "box":
        m = trimesh.creation.box(extents=(2.2, 1.6, 1.3))
        m.apply_transform(_rotation(3))
        return m
    if name == "torus":
        m = trimesh.creation.torus(major_radius=0.9, minor_radius=0.35, major_sections=48, minor_sections=24)
        m.apply_transform(_rotation(5))
        return m
    if name == "occlusion":  # a small sphere in front of a big one, partly covering it
        a = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        b = trimesh.creation.icosphere(subdivisions=2, radius=0.45)
        b.apply_translation((0.5, 0.3, -1.4))
        return trimesh.util.concatenate([a, b])
    raise KeyError(name)


def _frags(mesh, w2c, K, H, W, **kw):
    v = torch.tensor(mesh.vertices, dtype=torch.float64)[None]
    vc = camera.world_to_camera(v, w2c[None])
    return rasterize(vc, torch.tensor(mesh.faces), K[None], H, W, **kw), vc


# ---------------------------------------------------------------- camera


def test_look_at_axes_and_pixel_convention():
    w2c, K = _view((0.0, 0.0, -3.0), H=64, W=64, f=50.0)
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]], dtype=torch.float64)
    pc = camera.world_to_camera(pts, w2c[None])
    torch.testing.assert_close(pc[0, 0], torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64))
    uv = camera.project(pc, K[None])[0]
    torch.testing.assert_close(uv[0], torch.tensor([32.0, 32.0], dtype=torch.float64))  # principal point
    assert uv[1, 1] < 32.0  # world up is image up (y down)
    assert uv[2, 0] > 32.0  # looking along +z with y up, -x world is to the right
    # Rotation part is orthonormal with det +1.
    R = w2c[:3, :3]
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64))
    assert torch.det(R) > 0
    # OpenCV pixels: column 10 is centred at u = 10 and covers [9.5, 10.5). A vertical strip
    # [u - w, u + w] (rows all through) hits the columns whose centre it holds.
    def cols_hit(u, w):
        x, dx = (u - 32.0) / 50.0 * 3.0, w / 50.0 * 3.0
        quad = [[x - dx, -1.0, 3.0], [x + dx, -1.0, 3.0], [x + dx, 1.0, 3.0], [x - dx, 1.0, 3.0]]
        fr = rasterize(torch.tensor([quad], dtype=torch.float64), torch.tensor([[0, 1, 2], [0, 2, 3]]), K[None], 64, 64)
        return (fr.face_id[0] >= 0).any(0).nonzero()[:, 0].tolist()

    assert cols_hit(10.0, 0.02) == [10]  # a sliver at u = 10 is sampled by column 10
    assert cols_hit(10.5, 0.02) == []  # a pixel boundary: no centre inside
    # A 1 px strip centred on u holds exactly the centre of the pixel whose footprint contains u.
    assert cols_hit(10.49, 0.5) == [10]
    assert cols_hit(10.51, 0.5) == [11]
    assert camera.raster_coords(pc, K[None])[0, 0].tolist() == [32.5, 32.5]  # raster frame: +0.5


def test_tiny_square_covers_opencv_pixels():
    # A square with projected corners u in [3.6, 6.4], v in [2.6, 5.4] (z = 2, f = 10, c = 0) contains
    # the OpenCV centres u = 4, 5, 6 and v = 3, 4, 5: exactly columns 4..6 and rows 3..5.
    K = camera.intrinsics(10.0, 10.0, 0.0, 0.0, dtype=torch.float64)[None]
    z = 2.0
    corners = [(3.6, 2.6), (6.4, 2.6), (6.4, 5.4), (3.6, 5.4)]
    vc = torch.tensor([[[u * z / 10.0, v * z / 10.0, z] for u, v in corners]], dtype=torch.float64)
    torch.testing.assert_close(camera.project(vc, K)[0], torch.tensor(corners, dtype=torch.float64))
    fr = rasterize(vc, torch.tensor([[0, 1, 2], [0, 2, 3]]), K, 10, 10)
    expect = torch.zeros(10, 10, dtype=torch.bool)
    expect[3:6, 4:7] = True
    assert torch.equal(fr.face_id[0] >= 0, expect)


def test_camera_bad_input_raises():
    with pytest.raises(ValueError, match="world_to_cam"):
        camera.world_to_camera(torch.zeros(1, 4, 3), torch.zeros(1, 3, 4))
    with pytest.raises(ValueError, match="coincide"):
        camera.look_at((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="faces"):
        rasterize(torch.zeros(1, 3, 3), torch.tensor([[0, 1, 5]]), torch.eye(3)[None], 8, 8)
    with pytest.raises(ValueError, match=r"K: expected \[B,3,3\] with B=1, got <class 'list'>"):
        rasterize(torch.zeros(1, 3, 3), torch.tensor([[0, 1, 2]]), [[1.0, 0, 0], [0, 1, 0], [0, 0, 1]], 8, 8)
    with pytest.raises(ValueError, match="faces must be integer"):
        rasterize(torch.zeros(1, 3, 3), torch.tensor([[0.0, 1, 2]]), torch.eye(3)[None], 8, 8)


# ---------------------------------------------------------------- rasterize vs ray casting


@pytest.mark.parametrize("name", ["icosphere", "box", "torus", "occlusion"])
def test_rasterize_matches_ray_casting(name):
    mesh = _scene(name)
    H = W = 80
    w2c, K = _view((0.8, -0.6, -3.5), H=H, W=W, f=75.0)
    frags, _ = _frags(mesh, w2c, K, H, W)
    fid_ref, depth_ref = _raycast(mesh, w2c, K, H, W)
    fid = frags.face_id[0].numpy()
    cov, cov_ref = fid >= 0, fid_ref >= 0
    assert cov_ref.sum() > 0.15 * H * W
    assert (cov != cov_ref).sum() <= max(2, 0.005 * cov_ref.sum())
    both = cov & cov_ref
    agree = fid[both] == fid_ref[both]
    assert agree.mean() >= 0.995
    d = frags.depth[0].numpy()
    np.testing.assert_allclose(d[both][agree], depth_ref[both][agree], rtol=0, atol=1e-6)
    assert (d[~cov] == 0).all()


def test_occluder_wins_and_batch_views_are_independent():
    mesh = _scene("occlusion")
    H = W = 64
    views = [_view(e, H=H, W=W, f=60.0) for e in [(0.0, 0.0, -3.5), (3.5, 0.5, 0.0)]]
    w2c = torch.stack([v[0] for v in views])
    K = torch.stack([v[1] for v in views])
    v = torch.tensor(mesh.vertices, dtype=torch.float64)[None].expand(2, -1, -1)
    vc = camera.world_to_camera(v, w2c)
    fr = rasterize(vc, torch.tensor(mesh.faces), K, H, W)
    for b in range(2):
        single = rasterize(vc[b : b + 1], torch.tensor(mesh.faces), K[b : b + 1], H, W)
        assert torch.equal(single.face_id[0], fr.face_id[b])
    small = fr.face_id[0] >= 320  # faces of the small front sphere
    assert small.sum() > 50


# ---------------------------------------------------------------- rasterize vs slow loop


def _slow_rasterize(vc: np.ndarray, faces: np.ndarray, K: np.ndarray, H: int, W: int, near=1e-3):
    """Obvious reference: every OpenCV pixel centre (u, v) = (j, i) against every face, float64,
    solve for barycentrics."""
    fid = np.full((H, W), -1)
    bary = np.zeros((H, W, 3))
    depth = np.zeros((H, W))
    uv = (vc / vc[:, 2:3]) @ K.T
    for i in range(H):
        for j in range(W):
            p = np.array([j, i], dtype=np.float64)
            best = (math.inf, -1)
            for f, (a, b, c) in enumerate(faces):
                if min(vc[a, 2], vc[b, 2], vc[c, 2]) < near:
                    continue
                M = np.array([uv[a, :2] - uv[c, :2], uv[b, :2] - uv[c, :2]]).T
                if abs(np.linalg.det(M)) < 1e-12:
                    continue
                l0, l1 = np.linalg.solve(M, p - uv[c, :2])
                lam = np.array([l0, l1, 1 - l0 - l1])
                if (lam < 0).any():
                    continue
                z = 1.0 / (lam / vc[[a, b, c], 2]).sum()
                if z < best[0] or (z == best[0] and f > best[1]):
                    best = (z, f)
                    bary[i, j] = lam / vc[[a, b, c], 2] * z
            if best[1] >= 0:
                fid[i, j] = best[1]
                depth[i, j] = best[0]
    return fid, bary, depth


def _soup(seed, F=20):
    g = np.random.default_rng(seed)
    centres = g.uniform([-1, -1, 2.0], [1, 1, 4.0], size=(F, 1, 3))
    verts = (centres + g.normal(scale=0.5, size=(F, 3, 3))).reshape(-1, 3)
    faces = np.arange(3 * F).reshape(F, 3)
    faces[::2] = faces[::2, ::-1]  # both windings
    return verts, faces


@pytest.mark.parametrize("seed", [0, 1])
def test_rasterize_equals_slow_reference(seed):
    H, W = 16, 18
    verts, faces = _soup(seed)
    verts[5, 2] = -0.5  # one face crosses the near plane: culled
    K = np.array([[14.0, 0, 9.0], [0, 13.0, 8.0], [0, 0, 1]])
    vc = torch.tensor(verts)[None].expand(2, -1, -1).clone()
    vc[1, :, 0] += 0.3  # second view differs
    Kt = torch.tensor(K)[None].expand(2, -1, -1)
    fr = rasterize(vc, torch.tensor(faces), Kt, H, W)
    for b in range(2):
        fid, bary, depth = _slow_rasterize(vc[b].numpy(), faces, K, H, W)
        assert (fid >= 0).sum() > 40
        np.testing.assert_array_equal(fr.face_id[b].numpy(), fid)
        np.testing.assert_allclose(fr.bary[b].numpy(), bary, atol=1e-9)
        np.testing.assert_allclose(fr.depth[b].numpy(), depth, atol=1e-9)
    assert not (fr.face_id == 1).any()  # face 1 holds vertex 5 behind the near plane
    # Memory chunks of any size give the same image.
    tiny = rasterize(vc, torch.tensor(faces), Kt, H, W, chunk_pairs=7)
    assert torch.equal(tiny.face_id, fr.face_id) and torch.equal(tiny.depth, fr.depth)


def test_huge_face_is_chunked():
    # A face whose box spans far beyond the image covers everything with bounded chunks.
    vc = torch.tensor([[[-1e3, -1e3, 5.0], [1e3, -1e3, 5.0], [0.0, 1e3, 5.0]]], dtype=torch.float32)
    K = camera.intrinsics(100.0, 100.0, 32.0, 32.0)[None]
    fr = rasterize(vc, torch.tensor([[0, 1, 2]]), K, 64, 64, chunk_pairs=1000)
    assert (fr.face_id == 0).all()
    torch.testing.assert_close(fr.depth, torch.full_like(fr.depth, 5.0))


# ---------------------------------------------------------------- interpolate


def test_interpolate_is_perspective_correct():
    mesh = _scene("torus")
    H = W = 48
    w2c, K = _view((0.5, 1.0, -2.5), H=H, W=W, f=50.0)
    frags, vc = _frags(mesh, w2c, K, H, W)
    xyz = interpolate(vc, frags, vc, torch.tensor(mesh.faces), K[None])[0]  # [H,W,3]
    cov = frags.face_id[0] >= 0
    jj, ii = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy")
    # The interpolated camera point lies on the ray through the OpenCV pixel centre (u, v) = (j, i),
    # i.e. x / z = (j - cx) / fx, at the buffer depth.
    cx, cy = K[0, 2].item(), K[1, 2].item()
    torch.testing.assert_close(xyz[..., 0][cov] / xyz[..., 2][cov], ((jj - cx) / 50.0)[cov])
    torch.testing.assert_close(xyz[..., 1][cov] / xyz[..., 2][cov], ((ii - cy) / 50.0)[cov])
    torch.testing.assert_close(xyz[..., 2], frags.depth[0])
    assert (xyz[~cov] == 0).all()


# ---------------------------------------------------------------- topology and antialias vs loops


def _slow_opposites(faces):
    opp = -np.ones_like(faces)
    for f in range(len(faces)):
        for e in range(3):
            a, b = faces[f, e], faces[f, (e + 1) % 3]
            hits = [
                (g, k) for g in range(len(faces)) for k in range(3)
                if g != f and {faces[g, k], faces[g, (k + 1) % 3]} == {a, b}
            ]
            if len(hits) == 1:
                g, k = hits[0]
                opp[f, e] = faces[g, (k + 2) % 3]
    return opp


def test_edge_opposites_equals_loop():
    m = trimesh.creation.icosphere(subdivisions=1)
    faces = np.concatenate([m.faces[:-3], [[0, 1, 2], [0, 2, 1]]])  # open mesh + a non-manifold pair
    got = edge_opposites(torch.tensor(faces)).numpy()
    np.testing.assert_array_equal(got, _slow_opposites(faces))


def _slow_antialias(img, fid, depth, uv, z, faces, opp):
    """Loop reference of the rule in antialias.py, in OpenCV pixel coordinates uv [B,N,2] (`project`):
    pixel (i, j) is centred at (j, i), row/column line k at coordinate k.

    Foreground/foreground pairs: the first silhouette edge (of the triangles at a and its 3x3
    neighbours, not behind b) crossing the pair segment along its dominant direction.
    Foreground/background pairs: every silhouette edge walks the lines of its dominant direction;
    per pair the closest crossing wins.
    """
    B, H, W, C = img.shape
    out = img.copy()
    nbrs = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))

    def side(p0, p1, p):
        return (p1[0] - p0[0]) * (p[1] - p0[1]) - (p1[1] - p0[1]) * (p[0] - p0[0])

    def is_sil(b, f, e):
        P0, P1, Po = (uv[b, faces[f, (e + k) % 3]] for k in range(3))
        return opp[f, e] < 0 or side(P0, P1, Po) * side(P0, P1, uv[b, opp[f, e]]) >= 0

    def steep(b, f, e):
        P0, P1 = uv[b, faces[f, e]], uv[b, faces[f, (e + 1) % 3]]
        return abs(P1[1] - P0[1]) >= abs(P1[0] - P0[0])

    for b in range(B):
        # Foreground/foreground pairs.
        for i in range(H):
            for j in range(W):
                for di, dj in ((0, 1), (1, 0)):
                    i2, j2 = i + di, j + dj
                    if i2 >= H or j2 >= W or fid[b, i, j] == fid[b, i2, j2]:
                        continue
                    if fid[b, i, j] < 0 or fid[b, i2, j2] < 0:
                        continue
                    p, q = (i, j), (i2, j2)
                    a, o = (p, q) if depth[b][p] <= depth[b][q] else (q, p)
                    centre = (a[1], a[0])
                    ax = 0 if dj == 1 else 1  # coordinate along the pair
                    sgn = 1 if (o[0] - a[0]) + (o[1] - a[1]) > 0 else -1
                    done = False
                    for oi, oj in nbrs:
                        ci, cj = a[0] + oi, a[1] + oj
                        if done or not (0 <= ci < H and 0 <= cj < W):
                            continue
                        f = fid[b, ci, cj]
                        if f < 0 or depth[b, ci, cj] > depth[b][o]:
                            continue
                        for e in range(3):
                            if not is_sil(b, f, e) or steep(b, f, e) != (dj == 1):
                                continue
                            P0, P1 = uv[b, faces[f, e]], uv[b, faces[f, (e + 1) % 3]]
                            if P1[1 - ax] == P0[1 - ax]:
                                continue
                            s = (centre[1 - ax] - P0[1 - ax]) / (P1[1 - ax] - P0[1 - ax])
                            t = (P0[ax] + s * (P1[ax] - P0[ax]) - centre[ax]) * sgn
                            if 0 <= s <= 1 and 0 <= t <= 1:
                                tgt = a if t < 0.5 else o
                                out[b][tgt] += (0.5 - t) * (img[b][o] - img[b][a])
                                done = True
                                break
        # Foreground/background pairs, edge by edge.
        best = {}
        for f in range(len(faces)):
            for e in range(3):
                if not is_sil(b, f, e):
                    continue
                P0, P1, Po = (uv[b, faces[f, (e + k) % 3]] for k in range(3))
                ax = 0 if steep(b, f, e) else 1  # along the pair
                n_lines, n_along = (H, W) if ax == 0 else (W, H)
                lo, hi = sorted((P0[1 - ax], P1[1 - ax]))
                for line in range(n_lines):
                    lc = line
                    if not lo <= lc < hi:
                        continue
                    s = (lc - P0[1 - ax]) / (P1[1 - ax] - P0[1 - ax])
                    x = P0[ax] + s * (P1[ax] - P0[ax])
                    k = math.floor(x)  # pixel whose centre is just before the crossing
                    if k < 0 or k > n_along - 2:
                        continue
                    pix = [(line, k), (line, k + 1)] if ax == 0 else [(k, line), (k + 1, line)]
                    low_centre = (k, lc) if ax == 0 else (lc, k)
                    a, o = pix if side(P0, P1, low_centre) * side(P0, P1, Po) > 0 else pix[::-1]
                    if fid[b][a] < 0 or fid[b][o] >= 0:
                        continue
                    zc = 1.0 / ((1 - s) / z[b, faces[f, e]] + s / z[b, faces[f, (e + 1) % 3]])
                    t = abs(x - a[1 - ax])
                    key = (a, o) if a < o else (o, a)
                    if key not in best or zc <= best[key][0]:
                        best[key] = (zc, t, a, o)
        for _, t, a, o in best.values():
            tgt = a if t < 0.5 else o
            out[b][tgt] += (0.5 - t) * (img[b][o] - img[b][a])
    return out


def test_antialias_equals_slow_reference():
    mesh = trimesh.util.concatenate([trimesh.creation.icosphere(1, radius=1.0), trimesh.creation.icosphere(1, radius=0.5)])
    mesh.vertices[42:] += (0.5, 0.2, -1.2)
    H, W = 20, 22
    views = [_view(e, H=H, W=W, f=32.0) for e in [(0.0, 0.0, -3.5), (2.0, 1.0, -2.5)]]
    w2c = torch.stack([v[0] for v in views])
    K = torch.stack([v[1] for v in views])
    v = torch.tensor(mesh.vertices, dtype=torch.float64)[None].expand(2, -1, -1)
    vc = camera.world_to_camera(v, w2c)
    faces = torch.tensor(mesh.faces)
    fr = rasterize(vc, faces, K, H, W)
    colours = torch.rand(2, v.shape[1], 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    img = interpolate(colours, fr, vc, faces, K)
    img = torch.cat([(fr.face_id >= 0).double()[..., None], img], -1)
    got = antialias(img, fr, vc, faces, K)
    ref = _slow_antialias(
        img.numpy(), fr.face_id.numpy(), fr.depth.numpy(), camera.project(vc, K).numpy(),
        vc[..., 2].numpy(), mesh.faces, edge_opposites(faces).numpy(),
    )
    changed = np.abs(ref - img.numpy()).max(-1) > 1e-9
    assert changed.sum() > 30  # silhouettes and the occlusion boundary were blended
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-12)


@pytest.mark.parametrize("z_last", [0.0, -0.5])  # a vertex in the camera plane (inf) or behind it (mirrored)
def test_antialias_ignores_faces_crossing_the_camera_plane(z_last):
    H = W = 32
    m = trimesh.creation.icosphere(2)
    v = torch.tensor(m.vertices, dtype=torch.float64) + torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64)
    faces = torch.tensor(m.faces)
    K = camera.intrinsics(30.0, 30.0, W / 2, H / 2, dtype=torch.float64)[None]
    tri = torch.tensor([[0.1, 0.1, 2.0], [-0.5, 0.3, -1.0], [0.3, -0.4, z_last]], dtype=torch.float64)
    v_all = torch.cat([v, tri])[None].requires_grad_(True)
    f_all = torch.cat([faces, torch.arange(len(v), len(v) + 3)[None]])
    fr = rasterize(v_all.detach(), f_all, K, H, W)
    out = antialias((fr.face_id >= 0).double()[..., None], fr, v_all, f_all, K)
    fr0 = rasterize(v[None], faces, K, H, W)
    ref = antialias((fr0.face_id >= 0).double()[..., None], fr0, v[None], faces, K)
    assert torch.equal(fr.face_id, fr0.face_id)  # the crossing face is culled by the rasteriser
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)  # and has no silhouette in antialias
    out.sum().backward()
    assert torch.isfinite(v_all.grad).all() and v_all.grad[:, len(v):].abs().sum() == 0


def test_antialias_caches_topology_of_int32_faces():
    from avatar.render import antialias as aa_mod

    H = W = 16
    m = trimesh.creation.icosphere(1)
    vc = torch.tensor(m.vertices, dtype=torch.float64)[None] + torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64)
    faces = torch.tensor(m.faces, dtype=torch.int32)
    K = camera.intrinsics(20.0, 20.0, W / 2, H / 2, dtype=torch.float64)[None]
    fr = rasterize(vc, faces, K, H, W)
    img = (fr.face_id >= 0).double()[..., None]
    out = antialias(img, fr, vc, faces, K)
    assert aa_mod._TOPO_CACHE[0][0] is faces  # keyed on the caller's tensor, not a per-call int64 copy
    torch.testing.assert_close(out, antialias(img, fr, vc, faces.long(), K), rtol=0, atol=0)


# ---------------------------------------------------------------- mesh-level rendering


def _slow_vertex_normals(v, f):
    n = np.zeros_like(v)
    for a, b, c in f:
        fn = np.cross(v[b] - v[a], v[c] - v[a])
        n[[a, b, c]] += fn
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_vertex_normals_equal_loop_and_point_outward():
    m = _scene("torus")
    v = torch.tensor(m.vertices)[None].repeat(2, 1, 1)
    v[1] *= 2.0
    n = vertex_normals(v, torch.tensor(m.faces))
    np.testing.assert_allclose(n[0].numpy(), _slow_vertex_normals(m.vertices, m.faces), atol=1e-10)
    torch.testing.assert_close(n[0], n[1])
    s = trimesh.creation.icosphere(2)
    ns = vertex_normals(torch.tensor(s.vertices), torch.tensor(s.faces))
    assert ((ns * torch.tensor(s.vertices)).sum(-1) > 0.99).all()  # outward for trimesh winding
    flipped = vertex_normals(torch.tensor(s.vertices), torch.tensor(s.faces[:, ::-1].copy()))
    torch.testing.assert_close(flipped, -ns)


def test_render_mesh_outputs():
    m = trimesh.creation.icosphere(3)
    H = W = 64
    w2c, K = _view((0.0, 0.0, -3.0), H=H, W=W, f=60.0)
    v = torch.tensor(m.vertices, dtype=torch.float32)[None]
    faces = torch.tensor(m.faces)
    flow = torch.tensor(m.vertices[:, :2], dtype=torch.float32)
    out = render_mesh(v, faces, K[None].float(), w2c[None].float(), H, W, attrs={"flow": flow})
    hard = render_mesh(v, faces, K[None].float(), w2c[None].float(), H, W, antialias=False)
    cov = out["face_id"] >= 0
    assert torch.equal(out["mask"] > 0.5, cov)
    assert torch.equal(hard["mask"], cov.float())
    r = 60.0 * math.tan(math.asin(1 / 3))  # analytic silhouette radius in pixels
    assert abs(out["mask"].sum().item() - math.pi * r * r) < 0.02 * math.pi * r * r
    nrm = out["normals"][cov].norm(dim=-1)
    torch.testing.assert_close(nrm, torch.ones_like(nrm))
    assert (out["normals"][~cov] == 0).all()
    assert out["normals"][0, 32, 32, 2] < -0.99  # facing the camera: negative z
    assert out["normals"][0, 32, 50, 0] > 0.5  # right side of the sphere points right
    assert abs(out["depth"][0, 32, 32].item() - 2.0) < 5e-3  # polyhedron slightly inside the sphere
    assert out["flow"].shape == (1, H, W, 2)
    assert (out["flow"][out["mask"] == 0] == 0).all()
    torch.testing.assert_close(out["flow"][0, 32, 32], torch.zeros(2), atol=0.02, rtol=0)
    # Lambert with a head light: brightest at the centre, ambient where n . l <= 0.
    shaded = shade_lambert(torch.ones(1, H, W, 3), out["normals"], (0.0, 0.0, -1.0), ambient=0.2)
    assert shaded[0, 32, 32, 0] > 0.99 and shaded[0, 0, 0, 0] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="attrs"):
        render_mesh(v, faces, K[None].float(), w2c[None].float(), H, W, attrs={"flow": flow[:10]})
