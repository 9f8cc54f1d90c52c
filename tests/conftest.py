import warnings

# Drake's deprecation notices are not ours to fix and drown pytest's output.
warnings.filterwarnings("ignore", message=".*Deprecated.*")
