"""Flight logs (MCAP, PX4 ULog, TUM/EuRoC/KITTI, TravelUAV folders) into episode datasets."""

from nkbench.convert.api import ConvertResult, convert_logs
from nkbench.convert.log_inspect import inspect_log
from nkbench.convert.source_files import FileOutcome, detect_format
from nkbench.convert.sources import SOURCES, load_all

load_all()

__all__ = [
    "SOURCES",
    "ConvertResult",
    "FileOutcome",
    "convert_logs",
    "detect_format",
    "inspect_log",
]
