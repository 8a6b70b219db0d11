"""thesis_lib: the helper library behind the kit's notebooks.

Modules name the thesis section, algorithm, table or figure they implement.
"""

__version__ = "0.1.0"
