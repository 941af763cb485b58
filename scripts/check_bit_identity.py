"""Bit-identity check of the cgpdm models and the studies across a refactoring.

On fixed seeds and small synthetic data, fit :class:`cgpdm.CGPDM` and :class:`cgpdm.PCALinear` in
several settings and record their fits, predictions and a ``save`` -> ``load`` round trip, and run
tiny deterministic versions of the studies in :mod:`agents.studies` and record their numbers (not
their timings), as arrays in one ``.npz``; the cases are :func:`agents.studies.bit_identity.cases`.

    python scripts/check_bit_identity.py --record outputs/bit_identity_baseline.npz
    python scripts/check_bit_identity.py --compare outputs/bit_identity_baseline.npz

``--compare`` recomputes everything and checks each array against the stored one with
``np.array_equal`` (shape, dtype and every bit of every value); it prints one table row per
case and exits with status 1 if anything differs or is missing.
"""

from __future__ import annotations

import argparse
import sys

from agents.studies.bit_identity import (
    BitIdentityConfig,
    compare,
    read_record,
    report_comparison,
    run_bit_identity,
    write_record,
)
from cloth_gym import cli


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", type=cli.output_file(), help="write the results of this code to this .npz")
    mode.add_argument("--compare", type=cli.input_file(), help="check this code's results against this .npz")
    args = parser.parse_args(argv)
    result = run_bit_identity(BitIdentityConfig())
    if args.record is not None:
        write_record(result, args.record)
        print(f"recorded {result.n_arrays} arrays of {len(result.arrays)} cases to {args.record}")
        return 0
    comparison = compare(read_record(args.compare), result)
    print(report_comparison(comparison))
    print("bit-identical" if comparison.ok else "DIFFERENCES FOUND")
    return 0 if comparison.ok else 1


if __name__ == "__main__":
    sys.exit(main())
