//! Placeholder: this module is being written (issue 15); it has no content yet.
