"""A small ray caster for previews: spheres in a ``wp.Bvh``, a container ``wp.Mesh`` and a ground plane.

One thread per pixel: the nearest sphere along the ray (BVH of the spheres' boxes, exact
ray-sphere test), the nearest mesh hit (drawn half transparent so balls inside a cup show) and the
ground ``z = ground`` (checkered). Lambert shading with one directional light plus ambient.
"""

from __future__ import annotations

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})


@wp.func
def ray_sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float) -> float:
    """Smallest positive ray parameter of the hit of ``o + t d`` (unit ``d``) with a sphere, or -1."""
    oc = o - c
    b = wp.dot(oc, d)
    cc = wp.dot(oc, oc) - r * r
    disc = b * b - cc
    if disc < 0.0:
        return -1.0
    s = wp.sqrt(disc)
    t = -b - s
    if t > 0.0:
        return t
    t = -b + s
    if t > 0.0:
        return t
    return -1.0


@wp.func
def shade(n: wp.vec3, light: wp.vec3, albedo: wp.vec3) -> wp.vec3:
    """Lambert + ambient colour of a surface of unit normal ``n``."""
    lam = wp.max(wp.dot(n, light), 0.0)
    return albedo * (0.25 + 0.75 * lam)


@wp.kernel
def render_pixels(
    bvh: wp.uint64,
    centers: wp.array(dtype=wp.vec3),
    radii: wp.array(dtype=float),
    colors: wp.array(dtype=wp.vec3),
    mesh: wp.uint64,
    has_mesh: int,
    ground: float,
    eye: wp.vec3,
    fwd: wp.vec3,
    right: wp.vec3,
    up: wp.vec3,
    tan_half: float,
    width: int,
    height: int,
    light: wp.vec3,
    image: wp.array(dtype=wp.vec3),
):
    """Colour of every pixel (row-major, top row first) into ``image`` (width * height,)."""
    tid = wp.tid()
    px = tid % width
    py = tid / width
    aspect = float(width) / float(height)
    sx = (2.0 * (float(px) + 0.5) / float(width) - 1.0) * tan_half * aspect
    sy = (1.0 - 2.0 * (float(py) + 0.5) / float(height)) * tan_half
    d = wp.normalize(fwd + right * sx + up * sy)
    t_best = float(1.0e30)  # noqa: UP018
    hit = int(-1)  # noqa: UP018
    query = wp.bvh_query_ray(bvh, eye, d)
    k = int(0)  # noqa: UP018 (a dynamic Warp variable)
    while wp.bvh_query_next(query, k):
        t = ray_sphere(eye, d, centers[k], radii[k])
        if t > 0.0 and t < t_best:
            t_best = t
            hit = k
    col = wp.vec3(0.93, 0.95, 0.98)  # sky
    t_floor = float(1.0e30)  # noqa: UP018
    if d[2] < 0.0:
        t_floor = (ground - eye[2]) / d[2]
    if hit >= 0:
        p = eye + d * t_best
        col = shade(wp.normalize(p - centers[hit]), light, colors[hit])
    elif t_floor < 1.0e29 and t_floor > 0.0:
        p = eye + d * t_floor
        chk = (int(wp.floor(p[0] / 0.02)) + int(wp.floor(p[1] / 0.02))) % 2
        base = wp.vec3(0.62, 0.62, 0.6)
        if chk == 0:
            base = wp.vec3(0.72, 0.72, 0.7)
        col = shade(wp.vec3(0.0, 0.0, 1.0), light, base)
    if has_mesh != 0:
        q = wp.mesh_query_ray(mesh, eye, d, wp.min(t_best, t_floor))
        if q.result:
            n = wp.normalize(q.normal)
            if wp.dot(n, d) > 0.0:
                n = -n
            mc = shade(n, light, wp.vec3(0.75, 0.82, 0.9))
            col = mc * 0.55 + col * 0.45
    image[tid] = col
