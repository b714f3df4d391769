"""``python -m wormjax``: the ``wormjax`` command."""

from wormjax._app.cli import run

if __name__ == "__main__":
    run()
