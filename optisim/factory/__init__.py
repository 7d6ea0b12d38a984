"""Dataset factory: event-frame banks, composed and rendered samples, sharded builds."""
