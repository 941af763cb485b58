"""The synthetic benchmark systems of the test suite: re-exported from :mod:`cgpdm.benchmarks`
(the library owns them, so scripts use them without importing tests)."""

from cgpdm.benchmarks import (
                              SAMPLE_DT,
                              Pendulum,
                              SheetEmbedding,
                              SimulatedDataset,
                              TanhEmbedding,
                              benchmark_sequences,
                              lifted_cloth_sequences,
                              open_loop_error,
                              pendulum_sequences,
)

__all__ = ["SAMPLE_DT", "Pendulum", "SheetEmbedding", "SimulatedDataset", "TanhEmbedding", "benchmark_sequences",
           "lifted_cloth_sequences", "open_loop_error", "pendulum_sequences"]
