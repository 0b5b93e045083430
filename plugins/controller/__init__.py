"""The state controller: an explicit state machine from utterances and estimates to decisions and actions."""
