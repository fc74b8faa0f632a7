from jitgym.types import Track as Track  # moved; import it from jitgym.types
