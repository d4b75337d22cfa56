"""``python -m alas.eval [key=value ...]``: see ``alas.eval.run``."""

from alas.eval.run import main

main()
