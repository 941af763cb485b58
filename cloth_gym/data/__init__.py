"""Cloth trajectory datasets: collection with the PyBullet cloth, ``.npz`` files, the authors' CSV layout."""

from cloth_gym.data.collection import (
    PAPER_N_STEPS,
    PAPER_N_TRAJECTORIES,
    PAPER_RANGES_DEG,
    collect_dataset,
    collect_datasets,
    rollout_oscillation,
    trajectory_seed,
)
from cloth_gym.data.csv_io import csv_folder_name, export_csv, load_csv, load_csv_ranges, parse_csv_folder_name
from cloth_gym.data.dataset import (
    FORMAT_VERSION,
    ClothDataset,
    load_dataset,
    load_dataset_dir,
    npz_filename,
    AUTHORS_RESPONSE,
    response_statistics,
    save_dataset,
    select_yz,
    summary_markdown,
)

__all__ = [
    "FORMAT_VERSION",
    "PAPER_N_STEPS",
    "PAPER_N_TRAJECTORIES",
    "PAPER_RANGES_DEG",
    "ClothDataset",
    "collect_dataset",
    "collect_datasets",
    "csv_folder_name",
    "export_csv",
    "load_csv",
    "load_csv_ranges",
    "load_dataset",
    "load_dataset_dir",
    "npz_filename",
    "parse_csv_folder_name",
    "AUTHORS_RESPONSE",
    "response_statistics",
    "rollout_oscillation",
    "save_dataset",
    "select_yz",
    "summary_markdown",
    "trajectory_seed",
]
