"""Data the experiments read: the Section 7.2 training images (:mod:`.images`) and the Chapter 8
experience tuples, in memory (:mod:`.episodes`), in the kit's format (:mod:`.kit_format`) and in
the thesis's 2016 layout (:mod:`.layout_2016`)."""
