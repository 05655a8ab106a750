"""The readers of the dataset files on disk: each file format is read in one place."""
