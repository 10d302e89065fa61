"""Doors in and out of the episode store: HDF5 (robomimic, ALOHA) import, robomimic and LeRobot v3
export (and LeRobot import, for round trips). Every later stage reads only our Zarr stores.

Modules: `common` (state/action mapping, resampling, resizing, the shared episode writer),
`robomimic`, `aloha`, `lerobot`.
"""

FORMATS_IN = ("robomimic", "aloha", "lerobot")
FORMATS_OUT = ("robomimic", "lerobot")
