"""cgpdm.fitting: the options object, early stopping, and the progress bar's count."""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest

from cgpdm import CGPDM, PCALinear
from cgpdm.fitting import EarlyStopping, FitOptions


def _data(seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    Us = [rng.normal(size=(9, 1)) for _ in range(2)]
    Ys = [np.cumsum(np.concatenate([np.zeros((1, 1)), U]), 0) @ rng.normal(size=(1, 6))
          + 0.05 * rng.normal(size=(10, 6)) for U in Us]
    return Ys, Us


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_options_are_validated_and_unknown_ones_named() -> None:
    assert FitOptions().max_iter == 200 and FitOptions.from_kwargs({"tol": 0.0}).tol == 0.0
    with pytest.raises(TypeError, match="max_iters"):
        FitOptions.from_kwargs({"max_iters": 3})
    with pytest.raises(ValueError, match="history_size"):
        FitOptions(history_size=0)
    Ys, Us = _data()
    for model in (CGPDM(2), PCALinear(2)):
        with pytest.raises(TypeError, match="unknown_option"):
            model.fit(Ys, Us, unknown_option=1)


def test_early_stopping_keeps_the_best_state_and_counts_checks() -> None:
    stop = EarlyStopping(patience=2)
    stop.record(1.0, lambda: {"a": np.zeros(1)})
    stop.record(2.0, lambda: pytest.fail("not the best: no snapshot"))
    assert stop.best_error == 1.0 and not stop.should_stop
    stop.record(3.0, dict)
    assert stop.should_stop
    stop.record_final(0.5)
    assert stop.best_state is None  # the final parameters are the best


def test_history_counts_iterations_and_the_bar_shows_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    Ys, Us = _data()
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    model = CGPDM(2).fit(Ys, Us, max_iter=4, tol=0.0)
    assert model.n_iterations == len(model.loss_history) - 1 == 4
    assert "4/4" in terminal.getvalue()


def test_no_bar_when_stderr_is_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    Ys, Us = _data()
    model = CGPDM(2).fit(Ys, Us, max_iter=3, progress=True)
    assert capsys.readouterr().err == "" and model.n_iterations == len(model.loss_history) - 1
    assert CGPDM(2).fit(Ys, Us, max_iter=0).n_iterations == 0 and PCALinear(2).fit(Ys, Us).n_iterations == 0


def test_both_models_satisfy_the_model_contract() -> None:
    from cgpdm import LatentDynamicsModel

    Ys, Us = _data()
    for model in (CGPDM(2).fit(Ys, Us, max_iter=1), PCALinear(2).fit(Ys, Us)):
        assert isinstance(model, LatentDynamicsModel)
