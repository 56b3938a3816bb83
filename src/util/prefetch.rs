//! Loading ahead: one background thread loads the next items (reads and decodes images) while the caller
//! works on the current one, so that the reading time hides behind the work.

use std::sync::mpsc::sync_channel;

/// Calls `load` on each of `items` in order on a background thread, at most `depth` items ahead, and
/// `consume` on each item with its loaded value, in order, on this thread. Stops at `consume`'s first error
/// and returns it; the background thread then stops after the item it is loading.
pub fn for_each_prefetched<T, L, E>(
    items: &[T],
    depth: usize,
    load: impl Fn(&T) -> L + Sync,
    mut consume: impl FnMut(&T, L) -> Result<(), E>,
) -> Result<(), E>
where
    T: Sync,
    L: Send,
{
    std::thread::scope(|scope| {
        let (tx, rx) = sync_channel(depth.max(1));
        let load = &load;
        scope.spawn(move || {
            for item in items {
                if tx.send(load(item)).is_err() {
                    break;
                }
            }
        });
        for (item, loaded) in items.iter().zip(rx) {
            consume(item, loaded)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn items_come_in_order_with_their_loaded_values() {
        let items: Vec<u32> = (0..50).collect();
        let mut seen = Vec::new();
        let done: Result<(), ()> = for_each_prefetched(
            &items,
            3,
            |&i| i * 10,
            |&i, l| {
                seen.push((i, l));
                Ok(())
            },
        );
        assert_eq!(done, Ok(()));
        assert_eq!(seen, items.iter().map(|&i| (i, i * 10)).collect::<Vec<_>>());
    }

    #[test]
    fn the_first_error_stops_loading_within_depth_of_it() {
        let items: Vec<u32> = (0..1000).collect();
        let loaded = AtomicUsize::new(0);
        let load = |&i: &u32| {
            loaded.fetch_add(1, Ordering::SeqCst);
            i
        };
        let done = for_each_prefetched(&items, 2, load, |&i, _| if i == 5 { Err(i) } else { Ok(()) });
        assert_eq!(done, Err(5));
        // Items 0–5 consumed, at most 2 waiting in the channel and 1 being loaded when the error came.
        let n = loaded.load(Ordering::SeqCst);
        assert!((6..=9).contains(&n), "{n} items loaded");
    }
}
