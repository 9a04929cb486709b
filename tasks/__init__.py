"""Task command sources: state machines that play the operator through the command vector."""
