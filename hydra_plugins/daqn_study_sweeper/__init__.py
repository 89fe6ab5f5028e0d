"""DAQN's Hydra sweeper (study_sweeper.StudySweeper)."""
