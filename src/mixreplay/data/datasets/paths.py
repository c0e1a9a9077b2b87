"""Where a dataset lives: the data directory, checked dataset ids, the file names, the key of
our metadata, the error."""

from __future__ import annotations

import os
from pathlib import Path

from mixreplay.errors import MixreplayError

METADATA_FILE = "metadata.json"
EPISODE_FILE = "part-0.arrow"
HDF5_FILE = "main_data.hdf5"
META_KEY = "mixreplay"
"""The key of `metadata.json` under which our own fields sit (source, operators, ...)."""


class DatasetError(MixreplayError, ValueError):
    """A dataset is missing, malformed or incompatible; the message names the file and field."""


def default_data_dir() -> Path:
    """`$MIXREPLAY_DATA_DIR`, or `./data`."""
    return Path(os.environ.get("MIXREPLAY_DATA_DIR") or "data")


def check_dataset_id(dataset_id: str) -> str:
    """Refuse ids Minari cannot load: they must look like `[namespace/]name-vN`."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise DatasetError(
            f"dataset id {dataset_id!r}: must look like [namespace/]name-vN "
            "(letters, digits, '-', '_'; e.g. mixreplay/human-alice-v0)"
        ) from None
    return dataset_id


def dataset_path(dataset_id: str, data_dir: str | os.PathLike | None = None) -> Path:
    """The directory of dataset `dataset_id` (Minari's `MINARI_DATASETS_PATH/ID`)."""
    check_dataset_id(dataset_id)
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    return root / dataset_id
