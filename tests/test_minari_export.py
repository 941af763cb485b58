"""cloth_gym.data.minari_export: a dataset written to Minari loads back with minari.load_dataset (optional extra)."""

import numpy as np
import pytest

from cloth_gym.data import ClothDataset


def test_minari_round_trip(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from cloth_gym.data.minari_export import minari_dataset_id, to_minari

    rng = np.random.default_rng(0)
    P, N = 3, 11
    ds = ClothDataset(rng.normal(size=(P, N, 192)), rng.uniform(-0.1, 0.1, (P, N, 2)), np.zeros(P), np.zeros(P),
                      np.zeros(P), np.zeros(P, bool), 30.0)
    written = to_minari(ds, root=tmp_path)
    assert written.total_episodes == P and written.total_steps == P * (N - 1)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    loaded = minari.load_dataset(minari_dataset_id(30.0))
    for i, episode in enumerate(loaded.iterate_episodes()):
        np.testing.assert_array_equal(episode.observations, ds.Y[i].astype(np.float32))
        np.testing.assert_array_equal(episode.actions, ds.U[i, :-1].astype(np.float32))
        assert episode.truncations[-1] and not episode.terminations.any()
    to_minari(ds, root=tmp_path)  # re-export replaces the dataset


def test_minari_export_without_minari_names_the_extra(monkeypatch):
    import builtins

    from cloth_gym.data import minari_export

    real_import = builtins.__import__

    def no_minari(name, *args, **kwargs):
        if name.startswith("minari"):
            raise ImportError("no minari here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_minari)
    with pytest.raises(ImportError, match=r"cloth-cgpdm\[minari\]"):
        minari_export._import_minari()
