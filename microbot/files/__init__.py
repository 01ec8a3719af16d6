"""Files the package reads and writes with nothing heavier than PyYAML and JSON: atomic writes, strict JSON results,
where commands write, recipe fragments, the field models' files and ratings, the zoo's cards, the packaged data (so
the command line checks its input before it imports torch)."""
