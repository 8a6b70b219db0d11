"""What the experiments produce: the item registry, tables, plots and the saved artefacts of\nChapter 7 and Chapter 8."""
