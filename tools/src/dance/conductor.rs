//! The dance conductor's decisions (pure; see `dance` for the process).
