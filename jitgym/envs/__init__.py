"""The follow environment, its task and its Gymnasium registration."""
