"""dataset stage: exact ground truth, the dataset on disk (writer, reader), ``mirrorbench render``."""

from mirrorbench.dataset.groundtruth import frame_ground_truth
from mirrorbench.dataset.reader import load_dataset, verify_dataset
from mirrorbench.dataset.realistic import render_realistic_dataset
from mirrorbench.dataset.writer import render_dataset

__all__ = ["frame_ground_truth", "load_dataset", "render_dataset", "render_realistic_dataset", "verify_dataset"]
