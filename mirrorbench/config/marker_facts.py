"""The authors' nested marker: facts of their printed image (docs/facts.md). Pure data, shared by
the marker config's defaults and the marker model (``mirrorbench.markers``)."""

#: The authors' image: 10000 px square, outer black square spans pixels 613-9386, i.e. a white
#: quiet zone of 613 / (8774 / 7) = 0.489 cells on each side.
AUTHORS_QUIET_ZONE_CELLS = 613.0 / (8774.0 / 7.0)
