# Runs on every push: the same public check as `make check`, then nbval on the notebooks.
name: check
on: [push, pull_request, workflow_dispatch]
jobs:
  check:
    runs-on: ubuntu-24.04
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: environment.toml
      - name: set up the pinned environment (environment.toml)
        run: make venv PYTHON=python
      - name: make check (public cases only)
        run: make check
      - name: nbval — every cell runs without error
        if: always()
        env:
          MPLBACKEND: Agg
          DAY4_OUTPUT_DIR: ${{ runner.temp }}/day4-out
        run: .venv/bin/python -m pytest -q --nbval-lax --nbval-current-env -p no:cacheprovider notebooks/
