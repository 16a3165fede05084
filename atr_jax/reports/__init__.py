"""What a run writes and reads back: the report, tables, figures, MJCF files, grasps files."""
