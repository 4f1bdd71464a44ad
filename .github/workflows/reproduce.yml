# The reproducibility check a lab's CI runs on every commit (docs/engine.md, "A CI check"):
# set up by the README's Makefile, pull the run-cache of earlier runs from the actions cache,
# print the dry run's plan, run (restoring what the cache holds, computing the rest), gate on
# `mfm status`, recompute chosen stages with `mfm verify`, share the run-cache and keep the
# report. The steps themselves are .ci/reproduce, which the test suite runs against a smoke
# workspace pushed to a local folder (tests/engine/test_ci_workflow.py); actionlint checks this file.
name: reproduce

on:
  push:
    branches: [main]
  pull_request:
  workflow_dispatch:
    inputs:
      profile:
        description: "params profile to reproduce (paper takes hours without a warm cache)"
        type: choice
        options: [smoke, paper]
        default: smoke

permissions:
  contents: read

concurrency:
  group: reproduce-${{ github.ref }}
  cancel-in-progress: true

jobs:
  reproduce:
    runs-on: ubuntu-latest
    timeout-minutes: 300
    env:
      PROFILE: ${{ inputs.profile || 'smoke' }}
      REMOTE: ${{ github.workspace }}/.mfm-remote
      VERIFY: tactile.trials@ch3 tactile.images@ch3 dlo.analysis report
    steps:
      - uses: actions/checkout@v6

      - uses: actions/setup-python@v6
        with:
          python-version: "3.11"

      - name: Set up (the README's Makefile; torch's CPU build first, from PyTorch's CPU index)
        run: make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu

      - name: The run-cache of earlier runs
        uses: actions/cache/restore@v5
        with:
          path: .mfm-remote
          key: mfm-${{ env.PROFILE }}-${{ github.sha }}
          restore-keys: |
            mfm-${{ env.PROFILE }}-

      - name: Pull, plan, run, gate on status, verify
        run: .ci/reproduce

      - name: Share the run-cache with the next run
        if: success()
        run: .venv/bin/mfm push "$REMOTE"

      - name: Save the run-cache
        if: success()
        uses: actions/cache/save@v5
        with:
          path: .mfm-remote
          key: mfm-${{ env.PROFILE }}-${{ github.sha }}

      - name: Keep the report
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: report-${{ env.PROFILE }}
          path: artifacts/report/
          if-no-files-found: warn
