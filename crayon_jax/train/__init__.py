"""Training: teacher-forced steps over loader batches (``step.py``)."""
