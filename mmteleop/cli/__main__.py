"""``python -m mmteleop.cli``: the ``mmteleop`` command (:func:`mmteleop.cli.main.main`)."""

from mmteleop.cli.main import main

if __name__ == "__main__":
    main()
