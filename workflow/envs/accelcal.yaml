# Software of every rule (used with --use-conda; the Makefile's .venv installs the same pins
# and then the package accelcal, editable, from the checkout: the last line here).
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.txt
      - -e ../..
