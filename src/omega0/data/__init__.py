"""ω-HOME data: the LeRobot v3.0 dataset format, its reader, normalization, rotations and motion.

    from omega0.data import DatasetWriter, DatasetMeta, OmegaDataset, NormStats, make_dataloader
"""

from omega0.data.dataset import OmegaDataset, make_dataloader
from omega0.data.format import DatasetError, DatasetMeta
from omega0.data.normalize import NormStats
from omega0.data.video import VideoConfig
from omega0.data.writer import DatasetWriter

__all__ = ["DatasetError", "DatasetMeta", "DatasetWriter", "NormStats", "OmegaDataset", "VideoConfig",
           "make_dataloader"]
