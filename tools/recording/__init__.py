"""seeker tools: recording a trial to MCAP (writer, fast appender, reader, channel messages)."""
