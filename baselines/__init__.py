"""Reference estimators that fgnav's smoother is compared against."""
