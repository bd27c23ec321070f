"""misreward: reward misidentification in preference-based reward learning.

The package reads like the pipeline: ``tasks`` -> ``data`` -> ``teachers`` -> ``reward`` ->
``policy`` -> ``evaluation`` -> ``diagnostics`` -> ``pipeline`` (the cached stages end to end) ->
``studies`` -> ``reports``, with the commands (``cli``) on top; each imports only from those
before it (docs/architecture.md, "Layers")::

    from misreward import pipeline, tasks
    results = pipeline.run(pipeline.preset("quick", task="reacher"), "misreward_runs", "my-run")

Subpackages are imported on demand, so ``import misreward`` stays cheap.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("misreward")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
