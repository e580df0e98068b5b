//! A latest-value slot: a driver thread overwrites, readers take a copy of the newest value.
//! Writers never wait for readers, and a reader holds the lock only for a clone.

use std::sync::{Arc, Mutex};

/// Shared newest value plus a count of writes, so a reader can tell a new sample from a repeat.
pub struct LatestSlot<T> {
    inner: Arc<Mutex<(u64, Option<T>)>>,
}

impl<T> Clone for LatestSlot<T> {
    fn clone(&self) -> Self {
        LatestSlot { inner: Arc::clone(&self.inner) }
    }
}

impl<T: Clone> Default for LatestSlot<T> {
    fn default() -> Self {
        LatestSlot { inner: Arc::new(Mutex::new((0, None))) }
    }
}

impl<T: Clone> LatestSlot<T> {
    pub fn put(&self, value: T) {
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        g.0 += 1;
        g.1 = Some(value);
    }

    pub fn get(&self) -> Option<T> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner()).1.clone()
    }

    /// The newest value and how many values have been written so far.
    pub fn get_with_count(&self) -> (u64, Option<T>) {
        let g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        (g.0, g.1.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_newest_and_counts() {
        let s = LatestSlot::default();
        assert_eq!(s.get(), None::<u32>);
        s.put(1);
        s.clone().put(2);
        assert_eq!(s.get_with_count(), (2, Some(2)));
    }
}
