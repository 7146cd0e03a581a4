"""Small controllers for the tests: plug-ins named ``plugin_examples.<module>:<Class>`` (the
tests put tests/ on PYTHONPATH of the processes they start)."""
