# The documentation site: `make docs` builds it into .cache/site, `make test` builds it with --strict
# (a broken link, a missing page or anchor fails CI). Plain MkDocs and its readthedocs theme: no
# plug-ins, so the site needs nothing the test extra does not pin.
site_name: DAQN
site_description: Deep Auto-encoder and Q-Network (Kimura, 2018), reproduced and extended
docs_dir: docs
site_dir: .cache/site
theme: readthedocs
extra_css:
  - css/tables.css  # wide tables wrap their cells and scroll inside the page, never past it
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Using DAQN: usage.md
  - The camera game (RPS): rps.md
  - Atari Breakout: breakout.md
  - MinAtar: minatar.md
  - Your own environment: own-env.md
  - Pretraining objectives: objectives.md
  - Sweeps and studies: sweeps.md
  - Analysis and the verdict: analysis.md
  - Tracking and reviewing: tracking.md
  - Reliability: reliability.md
  - Beyond one machine: scale-out.md
  - Benchmarks: benchmarks.md
  - Results:
      - results/index.md
      - Studies:
          - results/default-run.md
          - results/sequential-cartpole.md
          - results/tuned-cartpole.md
          - results/tuned-rps.md
          - results/objectives-cartpole.md
          - results/breakout.md
          - results/minatar.md
          - results/across-tasks.md
          - results/intervals.md
          - results/speedups.md
      - Speed and cost:
          - results/speed-steps.md
          - results/speed-levers.md
          - results/speed-stacked-seeds.md
          - results/speed-many-seeds.md
          - results/study-50-seeds.md
          - results/speed-compile-optimizer.md
          - results/speed-videos.md
          - results/sweep-terminal.md
          - results/speed-launchers.md
          - results/speed-any-env.md
          - results/server-killed.md
          - results/cartpole-figure-history.md
          - results/cost.md
          - results/test-suite.md
  - Developing DAQN: development.md
