"""The kit's machinery below the algorithms: seeding, atomic files, flat parameter vectors,\nthe CPU's dispatch level, evaluators (in-process and a process pool), worker processes and Dask."""
