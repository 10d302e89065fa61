"""Doors in and out of the episode store: HDF5 (robomimic, ALOHA) import, robomimic and LeRobot v3
export (and LeRobot import, for round trips). Every later stage reads only our Zarr stores.

Modules: `common` (state/action mapping, resampling, resizing, the shared episode writer),
`robomimic`, `aloha`, `lerobot`.
"""

FORMATS_IN = ("robomimic", "aloha", "lerobot")
FORMATS_OUT = ("robomimic", "lerobot")


def import_dataset(fmt: str, paths: list[str], out: str, *, robot: str | None = None, task: str | None = None,
                   camera: str | None = None, size: int | None = None, fps: float | None = None,
                   fps_in: float | None = None, overwrite: bool = False, progress=None):
    """Import `paths` in format `fmt` (one of FORMATS_IN) into a new store `out`: the ImportSummary.
    robomimic and LeRobot take one input (a file, a folder); ALOHA takes episode files or their folder."""
    from pipelines.interop.common import ImportFormatError

    if fmt not in FORMATS_IN:
        raise ImportFormatError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS_IN)}")
    if fmt != "aloha" and len(paths) != 1:
        raise ImportFormatError(f"--format {fmt} takes one input, got {len(paths)}")
    if fmt == "robomimic":
        from pipelines.interop.robomimic import import_robomimic

        return import_robomimic(paths[0], out, robot=robot, task=task, camera=camera, size=size, fps=fps,
                                fps_in=fps_in, overwrite=overwrite, progress=progress)
    if fmt == "aloha":
        from pipelines.interop.aloha import ALOHA_FPS, import_aloha

        return import_aloha(paths, out, robot=robot or "aloha", task=task or "imported", camera=camera, size=size,
                            fps=fps, fps_in=fps_in or ALOHA_FPS, overwrite=overwrite, progress=progress)
    from pipelines.interop.lerobot import import_lerobot

    if size is not None or fps is not None:
        raise ImportFormatError("--size and --fps are not supported for LeRobot imports")
    return import_lerobot(paths[0], out, robot=robot, camera=camera, overwrite=overwrite, progress=progress)


def export_dataset(fmt: str, store: str, out: str, *, image_key: str = "rgb", overwrite: bool = False) -> dict:
    """Export `store` in format `fmt` (one of FORMATS_OUT) to `out` (robomimic: an .hdf5 file; LeRobot:
    a folder); an existing `out` is replaced only with `overwrite`. The export's summary."""
    from pathlib import Path

    if fmt not in FORMATS_OUT:
        raise ValueError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS_OUT)}")
    if Path(out).exists() and not overwrite:
        raise ValueError(f"{out} exists; pass --overwrite to replace it")
    if fmt == "robomimic":
        from pipelines.interop.robomimic import export_robomimic

        return export_robomimic(store, out, image_key=image_key)
    from pipelines.interop.lerobot import export_lerobot

    return export_lerobot(store, out, image_key=image_key, overwrite=overwrite)
