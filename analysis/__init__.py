"""MLflow runs -> one tidy pandas frame -> the paper's figures and tables."""
