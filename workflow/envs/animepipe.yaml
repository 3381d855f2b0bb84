# The software environment of every rule, for `snakemake --use-conda` (e.g. on a cluster
# without the project's .venv): Python and the animepipe package with its pinned-range
# dependencies from pyproject.toml. `make demo` / `make test` use .venv instead.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e ../..
