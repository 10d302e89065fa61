"""The episode store: one Zarr v3 group per dataset, in diffusion_policy's replay-buffer layout
(`data/<key>` time-concatenated arrays, `meta/episode_ends`, `meta/episode_<field>`).

Modules, one concept each:

- `layout`: the layout, keys, dtype and chunk rules, the format constants, `StoreError`, the checks
  of one episode against the layout, and the helpers that open and list the Zarr nodes.
- `episodes`: `EpisodeStore`, the class a dataset is created, read and appended through.
- `commit`: the writer lock, the episode commit (`episode_ends` last, one atomic metadata replace),
  the staged array replacement `ArrayWriter`, and the crash recovery of an append-mode open.
- `verify`: damage detection (`verify_store`, what `djepa data inspect` reports).

Import from here: `from pipelines.store import EpisodeStore, StoreError`.
"""

from pipelines.store.commit import ArrayWriter
from pipelines.store.episodes import EpisodeStore
from pipelines.store.layout import (CANONICAL_DTYPES, FORMAT, ORIENTATION, PADDED_KEYS, REQUIRED_META, VERSION,
                                    StoreError, StoreMismatchError, episode_kinds, package_versions, scene_id)
from pipelines.store.verify import verify_store

__all__ = [
    "EpisodeStore", "ArrayWriter", "StoreError", "StoreMismatchError", "scene_id", "verify_store",
    "package_versions", "FORMAT", "VERSION", "ORIENTATION", "REQUIRED_META",
    "episode_kinds", "CANONICAL_DTYPES", "PADDED_KEYS",
]
