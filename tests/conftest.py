"""The suite keeps no compiled programs between runs: commands run in-process or as children compile
afresh, whatever the developer's $CURIOJAX_COMPILE_CACHE (tests/test_compile_cache.py names its own)."""
import os

os.environ["CURIOJAX_COMPILE_CACHE"] = "none"
