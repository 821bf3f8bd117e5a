"""multicup operator console (viser): shows, asks, approves; owns no algorithm."""
