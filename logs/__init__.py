"""The MCAP logger process and log tools. Recorded runs land in this folder too (`logs/<time>.mcap`)."""
