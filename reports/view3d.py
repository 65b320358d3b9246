"""The 3D view of the QA report (pyvista): the solved track above the map surface.

:class:`Render3D` renders off-screen in a child process, so that a broken OpenGL stack can
only cost the figure, never the report; the child also writes the scene in true coordinates for
ParaView (:func:`write_scene_vtk`, ``view3d.vtm``). The child is forked from the report where
the platform can fork (it then starts with numpy and matplotlib imported, a third of its CPU
time), else started as ``python -m vgrav.reports.view3d``.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
import weakref
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["EXIT_RENDER", "EXIT_SCENE", "Render3D", "pyvista_available", "render_3d",
           "write_scene_vtk"]

#: colour map of a one-signed dg surface (as the report's figures)
SEQUENTIAL_CMAP = "cividis"


def pyvista_available() -> bool:
    """True if pyvista can be imported (the 3D view is optional)."""
    return importlib.util.find_spec("pyvista") is not None


class Render3D:
    """A 3D rendering running in a child process (start it early, collect it with
    :meth:`result`; the matplotlib figures are drawn meanwhile)."""

    def __init__(self, grid, track_xyz: Sequence[np.ndarray], *, band: str = "dg",
                 window: tuple[int, int] = (1200, 800), timeout: float = 90.0,
                 vertical_exaggeration: float = 5.0, vtk_path: str | os.PathLike | None = None,
                 reference_depth: float = float("nan")) -> None:
        self.timeout = timeout
        self._proc: subprocess.Popen | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._note = ""
        self.returncode: int | None = None
        self._start = time.monotonic()
        if not pyvista_available():
            self._note = ("pyvista is not installed (pip install 'vgrav[view3d]' for the 3D "
                          "view)")
            return
        if band not in grid.bands:
            self._note = f"the map has no {band} band"
            return
        self._tmp = tempfile.TemporaryDirectory(prefix="vgrav-3d-")
        npz = Path(self._tmp.name) / "scene.npz"
        self._png = Path(self._tmp.name) / "view.png"
        self.vtk_path = None if vtk_path is None else Path(vtk_path)
        nan = np.full_like(np.asarray(grid.bands[band], float), np.nan)
        np.savez(npz, x=grid.x, y=grid.y, v=grid.bands[band], tx=np.asarray(track_xyz[0]),
                 ty=np.asarray(track_xyz[1]), tz=np.asarray(track_xyz[2]),
                 window=np.asarray(window), vex=vertical_exaggeration,
                 xi=grid.bands.get("xi", nan), eta=grid.bands.get("eta", nan),
                 ref_depth=reference_depth,
                 vtk=str(self.vtk_path) if self.vtk_path is not None else "")
        self._err = Path(self._tmp.name) / "stderr.txt"
        self._proc = _start_child(npz, self._png, self._err)
        # if the report fails before collecting the view, the child does not outlive it
        weakref.finalize(self, _kill, self._proc)

    def result(self) -> tuple[bytes | None, str]:
        """Wait for the child (at most the rest of ``timeout``); (png or None, note)."""
        if self._proc is None:
            return None, self._note
        try:
            left = max(self.timeout - (time.monotonic() - self._start), 0.1)
            code = _wait(self._proc, left)
            if code is None:
                _kill(self._proc)
                return None, f"the 3D rendering did not finish in {self.timeout:g} s"
            png = self._png
            self.returncode = code
            if code != 0 or not png.exists() or png.stat().st_size == 0:
                err = self._err.read_text(errors="replace") if self._err.exists() else ""
                last = err.strip().splitlines()[-1:] or ["no message"]
                return None, f"the 3D rendering failed (exit {code}): {last[0][:200]}"
            note = "pyvista off-screen rendering"
            if self.vtk_path is not None and self.vtk_path.is_file():
                note += f"; the scene for ParaView: {self.vtk_path.name}"
            return png.read_bytes(), note
        finally:
            if self._tmp is not None:
                self._tmp.cleanup()
                self._tmp = None
            self._proc = None


def _start_child(npz: Path, png: Path, err: Path):
    """The rendering child: a forked process where the platform has fork (and this process may
    have multiprocessing children), else a new Python.

    Forked, the child starts with numpy and matplotlib already imported (pyvista imports
    pyplot): about 0.4 s of its ~1.7 s of CPU time. It is still a process of its own (a crash
    of the OpenGL stack costs only the figure), its stderr goes to ``err`` (VTK's C++ messages
    included), and it is forked with the report's heap frozen (see
    :func:`vgrav.reports.figures._forked_pool`).
    """
    from vgrav.pipeline.forking import fork_context

    # a daemonic process (a dask worker) may not have multiprocessing children: a new Python
    ctx = fork_context()
    if ctx is not None:
        import gc

        proc = ctx.Process(target=_child_main, args=(str(npz), str(png), str(err)),
                           name="vgrav-view3d", daemon=True)
        gc.freeze()
        try:
            proc.start()
        finally:
            gc.unfreeze()
        return proc
    env = dict(os.environ)
    env.setdefault("PYVISTA_OFF_SCREEN", "true")
    with open(err, "wb") as stderr:
        return subprocess.Popen([sys.executable, "-m", "vgrav.reports.view3d", "--render-3d",
                                 str(npz), str(png)], stdout=subprocess.DEVNULL, stderr=stderr,
                                env=env)


def _child_main(npz: str, png: str, err: str) -> None:
    """Entry of the forked child: stdout to /dev/null, stderr (file descriptor 2, so that
    VTK's messages go there too) to ``err``; exits with :func:`_render_3d_main`'s status."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    os.dup2(os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), 2)
    # the parent's sys.stdout/stderr may be other objects (a logging or test capture): the
    # child's Python messages (tracebacks) go to the same file descriptors as VTK's
    sys.stdout = open(1, "w", closefd=False)
    sys.stderr = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    code = _render_3d_main(npz, png)
    sys.stderr.flush()
    sys.exit(code)


def _wait(proc, timeout: float) -> int | None:
    """Exit status of the child (negative: killed by that signal), None after ``timeout`` s."""
    if isinstance(proc, subprocess.Popen):
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
    proc.join(timeout)
    return proc.exitcode


def _kill(proc) -> None:
    if isinstance(proc, subprocess.Popen):
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    elif proc.is_alive():
        proc.kill()
        proc.join()


def render_3d(grid, track_xyz: Sequence[np.ndarray], **kwargs) -> tuple[bytes | None, str]:
    """Off-screen pyvista view of the trajectory above the anomaly surface.

    The surface lies at the map's reference depth, warped by the anomaly (its height is
    proportional to ``band``) and coloured by it; the trajectory is drawn at the vehicle's depth.
    Depths are exaggerated ``vertical_exaggeration`` times. Keyword arguments as
    :class:`Render3D` (``band``, ``window``, ``timeout``, ``vertical_exaggeration``).

    Returns
    -------
    png : bytes or None
        The image, or None when it could not be made.
    note : str
        Why not (pyvista missing, rendering failed), or a description of the view.
    """
    return Render3D(grid, track_xyz, **kwargs).result()


#: exit status of the 3D child: the scene could not be built (a bug) / not rendered (graphics)
EXIT_SCENE, EXIT_RENDER = 3, 4


def _scene_3d(npz: str):
    """The pyvista meshes of the 3D view (no rendering yet)."""
    import pyvista as pv

    d = np.load(npz)
    x, y, v = d["x"], d["y"], d["v"]
    tx, ty, tz = d["tx"], d["ty"], d["tz"]
    vex = float(d["vex"])
    finite_v = v[np.isfinite(v)]
    cmap = ("RdBu_r" if finite_v.size and finite_v.min() < 0.0 < finite_v.max()
            else SEQUENTIAL_CMAP)
    x0, y0 = float(np.nanmean(x)), float(np.nanmean(y))
    # scene in km; depths exaggerated
    X, Y = np.meshgrid((x - x0) / 1e3, (y - y0) / 1e3)
    depth_ref = float(np.nanmedian(tz)) if np.isfinite(tz).any() else 0.0
    finite = v[np.isfinite(v)]
    span = float(np.ptp(finite)) if finite.size else 1.0
    extent = max(float(np.ptp(X)), float(np.ptp(Y)), 1e-3)
    warp = 0.08 * extent / (span if span > 0 else 1.0)
    base = -(depth_ref * vex / 1e3) - 0.15 * extent
    Z = base + warp * np.nan_to_num(v - (np.nanmedian(finite) if finite.size else 0.0))
    surf = pv.StructuredGrid(X, Y, Z)
    # VTK's bundled font has no Greek letters: plain names in the 3D scene
    surf["dg (mGal)"] = v.ravel(order="F")
    ok = np.isfinite(tx) & np.isfinite(ty) & np.isfinite(tz)
    pts = np.column_stack([(tx[ok] - x0) / 1e3, (ty[ok] - y0) / 1e3, -tz[ok] * vex / 1e3])
    line = pv.lines_from_points(pts[:: max(pts.shape[0] // 20000, 1)]) if len(pts) >= 2 else None
    surf.field_data["cmap"] = [cmap]
    return surf, line, vex, tuple(int(w) for w in d["window"])


def write_scene_vtk(npz: str, path: str | os.PathLike) -> Path:
    """The 3D scene in true coordinates for ParaView: a VTK multiblock file (``.vtm`` plus the
    folder of the same stem with one file per block).

    Blocks: ``map`` (StructuredGrid of the map nodes at the reference depth, projected x, y in
    m, z = -depth, point data ``dg (mGal)``, ``xi (arcsec)``, ``eta (arcsec)``), ``track``
    (PolyData line of the solved states, z = -depth, at most 20 000 points) and
    ``deflection`` (PolyData: one arrow per mapped node along the horizontal deflection
    vector (eta east, xi north), point data ``deflection (arcsec)`` and its length). Depths are
    not exaggerated.
    """
    import pyvista as pv

    d = np.load(npz)
    x, y, v = d["x"], d["y"], d["v"]
    xi, eta = d["xi"], d["eta"]
    tz = d["tz"]
    ref = float(d["ref_depth"])
    if not np.isfinite(ref):
        ref = float(np.nanmedian(tz)) if np.isfinite(tz).any() else 0.0
    X, Y = np.meshgrid(x, y)
    surf = pv.StructuredGrid(X, Y, np.full_like(X, -ref))
    surf["dg (mGal)"] = v.ravel(order="F")
    surf["xi (arcsec)"] = xi.ravel(order="F")
    surf["eta (arcsec)"] = eta.ravel(order="F")
    ok = np.isfinite(d["tx"]) & np.isfinite(d["ty"]) & np.isfinite(tz)
    pts = np.column_stack([d["tx"][ok], d["ty"][ok], -tz[ok]])
    blocks = {"map": surf}
    if len(pts) >= 2:
        blocks["track"] = pv.lines_from_points(pts[:: max(pts.shape[0] // 20000, 1)])
    good = np.isfinite(xi) & np.isfinite(eta)
    if good.any():
        cloud = pv.PolyData(np.column_stack([X[good], Y[good], np.full(good.sum(), -ref)]))
        vec = np.column_stack([eta[good], xi[good], np.zeros(good.sum())])
        cloud["deflection (arcsec)"] = vec
        cloud["|deflection| (arcsec)"] = np.linalg.norm(vec, axis=1)
        spacing = float(np.median(np.diff(x))) if x.size > 1 else 1.0
        top = float(np.nanmax(np.linalg.norm(vec, axis=1))) or 1.0
        blocks["deflection"] = cloud.glyph(orient="deflection (arcsec)", scale=
                                           "|deflection| (arcsec)", factor=0.9 * spacing / top)
    path = Path(path)
    pv.MultiBlock(blocks).save(str(path))
    return path


def _render_3d_main(npz: str, png: str) -> int:
    import traceback

    try:
        surf, line, vex, window = _scene_3d(npz)
        vtk = str(np.load(npz)["vtk"])
        if vtk:
            write_scene_vtk(npz, vtk)
    except Exception:
        traceback.print_exc()
        return EXIT_SCENE
    try:
        import pyvista as pv

        pl = pv.Plotter(off_screen=True, window_size=window)
        pl.set_background("white")
        pl.add_mesh(surf, scalars="dg (mGal)", cmap=str(surf.field_data["cmap"][0]),
                    nan_opacity=0.0,
                    smooth_shading=True,
                    scalar_bar_args={"title": "dg (mGal)", "color": "black", "vertical": True,
                                     "position_x": 0.88, "position_y": 0.15})
        if line is not None:
            pl.add_mesh(line, color="black", line_width=2.5)
        pl.show_bounds(xtitle="east (km)", ytitle="north (km)",
                       ztitle=f"depth x{vex:g} (km)", color="black", grid=False,
                       location="outer", font_size=10)
        pl.view_isometric()
        pl.camera.zoom(1.15)
        pl.screenshot(png)
        pl.close()
    except Exception:
        traceback.print_exc()
        return EXIT_RENDER
    return 0


if __name__ == "__main__":  # child process of render_3d
    if len(sys.argv) == 4 and sys.argv[1] == "--render-3d":
        sys.exit(_render_3d_main(sys.argv[2], sys.argv[3]))
    print("usage: python -m vgrav.reports.view3d --render-3d SCENE.npz OUT.png", file=sys.stderr)
    sys.exit(2)
