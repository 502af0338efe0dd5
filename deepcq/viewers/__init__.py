"""What reads finished runs back: learning curves (:mod:`.plot`), greedy rollouts and GIFs
(:mod:`.evaluate`, :mod:`.animate`) and the figures of the docs pages (:mod:`.figures`)."""
