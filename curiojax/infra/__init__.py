"""What every stage leans on: one-line errors (`errors`), atomic files and device facts (`io`), progress
lines (`progress`), the compilation cache (`compile_cache`), devices and their shares (`shard`,
`memory`), raw and typed keys (`prng`) and the checked configuration keys (`spec`)."""
