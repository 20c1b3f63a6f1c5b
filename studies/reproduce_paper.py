"""Reproduce the paper's scenarios and audit its claims (same code as ``lbcs reproduce``).

python studies/reproduce_paper.py --out out_reproduce          # full: 0–300 s, 3 angle sets
python studies/reproduce_paper.py --out /tmp/r --t1 5 --max-steps 20000 --n-save 51 --angle-sets default
"""

import sys

from lbcs_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
