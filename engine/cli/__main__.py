"""``python -m engine.cli``: the ``egoengine`` command."""

from engine.cli import main

if __name__ == "__main__":  # not when a spawned worker (Dask, multiprocessing) re-imports it
    raise SystemExit(main())
