//! Evaluation order of things that read other nodes (spring joints, node constraints): each
//! after the ones it depends on, in time linear in the file's size (hierarchies can be deep).

use crate::model::Node;

/// For every node, the nearest node at or above it for which `marked` holds.
pub(crate) fn nearest_marked(
    nodes: &[Node],
    node_order: &[usize],
    marked: &[bool],
) -> Vec<Option<usize>> {
    let mut nearest = vec![None; nodes.len()];
    for &n in node_order {
        nearest[n] = if marked[n] {
            Some(n)
        } else {
            nodes[n].parent.and_then(|p| nearest[p])
        };
    }
    nearest
}

/// Items `0..count` ordered so that each comes after its dependencies (`dependencies(i)`),
/// otherwise in their own order, as a depth-first visit in that order would; and an item that
/// depends on itself through others, if any (that dependency is then left out).
pub(crate) fn dependency_order(
    count: usize,
    dependencies: impl Fn(usize) -> Vec<usize>,
) -> (Vec<usize>, Option<usize>) {
    #[derive(Clone, Copy, PartialEq)]
    enum State {
        New,
        Visiting,
        Done,
    }
    let mut state = vec![State::New; count];
    let mut order = Vec::with_capacity(count);
    let mut cycle = None;
    for start in 0..count {
        if state[start] != State::New {
            continue;
        }
        // (item, its dependencies, how many of them are handled)
        let mut stack = vec![(start, dependencies(start), 0)];
        state[start] = State::Visiting;
        while let Some((item, deps, next)) = stack.last_mut() {
            if let Some(&d) = deps.get(*next) {
                *next += 1;
                match state[d] {
                    State::Done => {}
                    State::Visiting => cycle = cycle.or(Some(d)),
                    State::New => {
                        state[d] = State::Visiting;
                        let deps = dependencies(d);
                        stack.push((d, deps, 0));
                    }
                }
            } else {
                state[*item] = State::Done;
                order.push(*item);
                stack.pop();
            }
        }
    }
    (order, cycle)
}
