"""Datasets of any task: where they live, and reading any local Minari dataset.

A dataset `ID` lives in `DATA_DIR/ID/data/` in Minari's layout, so `minari.load_dataset(ID)`
opens it when `MINARI_DATASETS_PATH=DATA_DIR`. Our own fields sit under the `"mixreplay"`
key (`META_KEY`) of its `metadata.json`. Nothing is ever unpickled.

Modules: `paths` (where a dataset lives, the file names, the error) and `minari_source`
(`load_minari_transitions`, `describe`), which reads any local Minari dataset of a task as
demonstrations or self-exploration. ObstacleNav's own dataset format (writing, appending
episode by episode, loading with its environment parameters checked) is a task's:
`mixreplay.tasks.obstacle_nav.datasets`.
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

__all__ = [
    "EPISODE_FILE",
    "HDF5_FILE",
    "METADATA_FILE",
    "META_KEY",
    "DatasetError",
    "check_dataset_id",
    "dataset_path",
    "default_data_dir",
]
