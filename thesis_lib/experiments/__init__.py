"""The thesis's experiments: every budget knob (:mod:`.budgets`), the one local / worker\nprocesses / Dask dispatch (:mod:`.sweep`), variants, and Chapter 7's and Chapter 8's runs."""
