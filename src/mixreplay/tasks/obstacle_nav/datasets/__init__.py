"""ObstacleNav's Minari datasets: writing, appending episode by episode, loading.

A dataset `ID` lives in `DATA_DIR/ID/data/` in Minari's layout (`mixreplay.data.datasets`),
so `minari.load_dataset(ID)` opens it when `MINARI_DATASETS_PATH=DATA_DIR`. We write
Minari's `arrow` format: one directory per episode (`data/<i>/part-0.arrow` +
`data/<i>/metadata.json`), which makes appending safe. An episode is written into a hidden
staging directory and moved into place with one `rename`, then the dataset's
`metadata.json` (which holds the episode count Minari reads) is replaced atomically; so a
kill at any instant leaves every earlier episode readable, and at worst one
finished-but-uncounted episode directory, which the next `EpisodeWriter` adopts.
`write_transitions` builds a whole dataset in a hidden directory and renames it into place.
Minari's `hdf5` format is also written (on request) and read.

Our own fields sit under the `"mixreplay"` key of `metadata.json`: source, operator(s),
the full environment parameters, the package version and whatever the caller adds
(demonstrator settings, agent hash). Nothing is ever unpickled.

Modules, each importing only those before it: `metadata` (metadata and validation),
`arrow` and `hdf5` (the two Minari formats), `writer` (`write_transitions`,
`EpisodeWriter`) and `reading` (`dataset_metadata`, `load_transitions`). Where a dataset
lives and the error (`dataset_path`, `DatasetError`, ...) are any task's
(`mixreplay.data.datasets.paths`), re-exported here with the same names.
"""

from mixreplay.data.datasets.paths import (
    EPISODE_FILE,
    HDF5_FILE,
    META_KEY,
    METADATA_FILE,
    DatasetError,
    check_dataset_id,
    dataset_path,
    default_data_dir,
)
from mixreplay.tasks.obstacle_nav.datasets.metadata import DATA_FORMATS, SOURCE_FLAGS, SOURCES
from mixreplay.tasks.obstacle_nav.datasets.reading import dataset_metadata, load_transitions
from mixreplay.tasks.obstacle_nav.datasets.writer import EpisodeWriter, write_transitions

__all__ = [
    "DATA_FORMATS",
    "EPISODE_FILE",
    "HDF5_FILE",
    "METADATA_FILE",
    "META_KEY",
    "SOURCES",
    "SOURCE_FLAGS",
    "DatasetError",
    "EpisodeWriter",
    "check_dataset_id",
    "dataset_metadata",
    "dataset_path",
    "default_data_dir",
    "load_transitions",
    "write_transitions",
]
