"""Pure numerics of the 3RRR compliant micromotion stage (Lu, Handley, Yong, Eales).

Nothing in this package touches the web, threads, clocks or files; everything is
deterministic given its inputs (random generators are passed in, never global).
"""
