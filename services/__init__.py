"""softhand's services: one folder (package) per OS process."""
