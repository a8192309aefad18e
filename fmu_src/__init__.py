"""FMU classes (thin PythonFMU glue); installed beside tpsmc so `tpsmc build` finds them."""
