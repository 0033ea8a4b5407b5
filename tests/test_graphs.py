"""Interaction graphs: constructors, generators, κ-hop neighbourhoods, diameter, bad input.

Reference answers come from networkx (shortest-path lengths, diameter, generators) and from
brute force (pairwise distances of the random geometric graph).
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp

from netmorl import graphs


def random_graphs() -> list[nx.Graph]:
    """Seeded Erdős–Rényi graphs, sparse (often disconnected) to dense, plus edge cases."""
    out = [nx.gnp_random_graph(n, p, seed=seed)
           for seed, (n, p) in enumerate(itertools.product([1, 2, 7, 15, 30], [0.08, 0.3, 0.7]))]
    out += [nx.path_graph(9), nx.cycle_graph(10), nx.star_graph(6), nx.complete_graph(5),
            nx.empty_graph(4)]
    return out


def edge_set(graph: graphs.InteractionGraph) -> set[tuple[int, int]]:
    return {(int(u), int(v)) for u, v in graph.edges()}


def nx_edge_set(g: nx.Graph) -> set[tuple[int, int]]:
    return {(min(u, v), max(u, v)) for u, v in g.edges() if u != v}


# ---- constructors --------------------------------------------------------------------------
@pytest.mark.parametrize("g", random_graphs(), ids=lambda g: f"n{g.number_of_nodes()}")
def test_constructors_agree(g: nx.Graph) -> None:
    n = g.number_of_nodes()
    built = [
        graphs.from_networkx(g),
        graphs.from_edges(n, list(g.edges())),
        graphs.from_adjacency(nx.to_numpy_array(g, nodelist=range(n))),
        graphs.from_adjacency(sp.csr_matrix(nx.to_numpy_array(g, nodelist=range(n)))),
    ]
    expected = nx_edge_set(g)
    degrees = np.array([g.degree(i) for i in range(n)])
    for graph in built:
        assert graph.n == n
        assert edge_set(graph) == expected
        assert graph.num_edges == len(expected)
        np.testing.assert_array_equal(graph.degrees(), degrees)
        for i in range(n):
            np.testing.assert_array_equal(graph.neighbours_of(i), sorted(g.neighbors(i)))
    # The adjacency matrix and the networkx view round-trip.
    dense = built[0].adjacency().toarray()
    np.testing.assert_array_equal(dense, nx.to_numpy_array(g, nodelist=range(n)))
    assert nx_edge_set(built[0].to_networkx()) == expected


def test_edge_list_merges_duplicates_reversals_and_drops_self_loops() -> None:
    graph = graphs.from_edges(4, [(0, 1), (1, 0), (0, 1), (2, 2), (3, 2)])
    assert edge_set(graph) == {(0, 1), (2, 3)}
    np.testing.assert_array_equal(graph.degrees(), [1, 1, 1, 1])
    # The diagonal of an adjacency matrix is ignored too.
    adj = np.eye(3) + np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    assert edge_set(graphs.from_adjacency(adj)) == {(0, 1)}


def test_networkx_nodes_are_relabelled_in_node_order() -> None:
    g = nx.Graph()
    g.add_nodes_from(["c", "a", "b"])
    g.add_edges_from([("c", "b")])
    assert edge_set(graphs.from_networkx(g)) == {(0, 2)}


# ---- generators ----------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 4, 9])
def test_ring_line_star(n: int) -> None:
    ring, line, star = graphs.ring(n), graphs.line(n), graphs.star(n)
    assert ring.num_edges == (n if n >= 3 else n - 1)
    assert line.num_edges == n - 1
    assert star.num_edges == n - 1
    if n >= 3:
        np.testing.assert_array_equal(ring.degrees(), np.full(n, 2))
        assert edge_set(ring) == nx_edge_set(nx.cycle_graph(n))
    assert edge_set(line) == nx_edge_set(nx.path_graph(n))
    expected_line = np.minimum(2, (np.arange(n) > 0).astype(int) + (np.arange(n) < n - 1))
    np.testing.assert_array_equal(line.degrees(), expected_line)
    np.testing.assert_array_equal(star.degrees(), [n - 1] + [1] * (n - 1))


@pytest.mark.parametrize(("rows", "cols"), [(1, 1), (1, 5), (3, 3), (4, 6)])
def test_grid(rows: int, cols: int) -> None:
    graph = graphs.grid(rows, cols)
    assert graph.n == rows * cols
    assert graph.num_edges == rows * (cols - 1) + cols * (rows - 1)
    reference = nx.relabel_nodes(nx.grid_2d_graph(rows, cols), lambda rc: rc[0] * cols + rc[1])
    assert edge_set(graph) == nx_edge_set(reference)
    assert graph.degrees().sum() == 2 * graph.num_edges


@pytest.mark.parametrize(("n", "radius", "seed"), [(20, 0.3, 0), (40, 0.2, 3), (5, 2.0, 1)])
def test_random_geometric_matches_brute_force_distances(n: int, radius: float, seed: int) -> None:
    pos = np.random.default_rng(seed).random((n, 2))
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    expected = {(i, j) for i in range(n) for j in range(i + 1, n) if dist[i, j] <= radius}
    graph = graphs.random_geometric(n, radius, seed)
    assert edge_set(graph) == expected
    assert edge_set(graphs.random_geometric(n, radius, seed)) == expected  # seeded
    if 0 < len(expected) < n * (n - 1) // 2:
        assert edge_set(graphs.random_geometric(n, radius, seed + 1)) != expected


# ---- κ-hop neighbourhoods ------------------------------------------------------------------
@pytest.mark.parametrize("kappa", [0, 1, 2, 3])
def test_neighbourhoods_match_networkx_shortest_paths(kappa: int) -> None:
    for g in random_graphs():
        n = g.number_of_nodes()
        nbh = graphs.from_networkx(g).neighbourhoods(kappa)
        assert nbh.kappa == kappa
        assert nbh.index.dtype == np.int32 and nbh.mask.dtype == np.bool_
        assert nbh.index.shape == nbh.mask.shape == (n, nbh.width)
        members = [set(nx.single_source_shortest_path_length(g, i, cutoff=kappa))
                   for i in range(n)]
        assert nbh.width == max(len(m) for m in members)
        np.testing.assert_array_equal(nbh.sizes, [len(m) for m in members])
        for i in range(n):
            row, mask = nbh.index[i], nbh.mask[i]
            k = len(members[i])
            assert row[0] == i and mask[0]  # slot 0 is the agent itself
            np.testing.assert_array_equal(row[1:k], sorted(members[i] - {i}))  # then increasing
            assert mask[:k].all() and not mask[k:].any()  # real members first, then padding
            assert (row[k:] == i).all()  # padding repeats the agent


def test_neighbourhoods_kappa_zero_is_self_and_large_kappa_is_component() -> None:
    g = nx.disjoint_union(nx.path_graph(4), nx.cycle_graph(3))
    graph = graphs.from_networkx(g)
    zero = graph.neighbourhoods(0)
    np.testing.assert_array_equal(zero.index[:, 0], np.arange(7))
    assert zero.width == 1 and zero.mask.all()
    big = graph.neighbourhoods(10)
    assert big.width == 4
    np.testing.assert_array_equal(big.sizes, [4, 4, 4, 4, 3, 3, 3])
    # Cached: asking again returns the same object.
    assert graph.neighbourhoods(10) is big


# ---- diameter ------------------------------------------------------------------------------
def test_diameter_and_connectivity_match_networkx() -> None:
    checked = 0
    for g in random_graphs() + [nx.grid_2d_graph(3, 5), nx.balanced_tree(2, 3)]:
        g = nx.convert_node_labels_to_integers(g)
        graph = graphs.from_networkx(g)
        assert graph.is_connected() == nx.is_connected(g)
        if nx.is_connected(g):
            assert graph.diameter() == nx.diameter(g)
            checked += 1
        else:
            with pytest.raises(ValueError, match="disconnected"):
                graph.diameter()
    assert checked >= 10
    assert graphs.ring(9).diameter() == 4
    assert graphs.line(9).diameter() == 8
    assert graphs.grid(3, 4).diameter() == 5
    assert graphs.star(7).diameter() == 2
    assert graphs.ring(1).diameter() == 0


# ---- bad input -----------------------------------------------------------------------------
def test_negative_or_non_integer_kappa() -> None:
    graph = graphs.ring(5)
    with pytest.raises(ValueError, match="-1"):
        graph.neighbourhoods(-1)
    with pytest.raises(TypeError, match="1.5"):
        graph.neighbourhoods(1.5)  # type: ignore[arg-type]


def test_node_out_of_range() -> None:
    with pytest.raises(ValueError, match="7"):
        graphs.from_edges(5, [(0, 1), (2, 7)])
    with pytest.raises(ValueError, match="-2"):
        graphs.from_edges(5, [(-2, 1)])
    with pytest.raises(ValueError, match="5"):
        graphs.ring(5).neighbours_of(5)


def test_empty_graph() -> None:
    with pytest.raises(ValueError, match="empty"):
        graphs.from_networkx(nx.Graph())
    with pytest.raises(ValueError, match="empty"):
        graphs.from_adjacency(np.zeros((0, 0)))
    with pytest.raises(ValueError, match="n=0"):
        graphs.from_edges(0, [])
    for bad in (0, -3):
        with pytest.raises(ValueError, match=str(bad)):
            graphs.ring(bad)
    with pytest.raises(ValueError, match="rows"):
        graphs.grid(0, 3)


def test_directed_graph_is_rejected() -> None:
    with pytest.raises(ValueError, match="DiGraph"):
        graphs.from_networkx(nx.DiGraph([(0, 1)]))


def test_bad_adjacency() -> None:
    with pytest.raises(ValueError, match="not symmetric"):
        graphs.from_adjacency(np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0]]))
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        graphs.from_adjacency(np.zeros((2, 3)))


def test_bad_geometric_radius() -> None:
    with pytest.raises(ValueError, match="radius"):
        graphs.random_geometric(5, 0.0, seed=0)


def _relay_by_simulation(graph, hops):
    """Send every agent's number to its ``hops``-ball link by link: breadth-first from each
    source, each newly reached agent taking it from its lowest-id neighbour one hop nearer;
    count what each agent sends."""
    neighbours = {i: sorted(int(j) for j in graph.indices[graph.indptr[i]:graph.indptr[i + 1]])
                  for i in range(graph.n)}
    sent = np.zeros(graph.n, np.int64)
    for source in range(graph.n):
        distance = {source: 0}
        frontier = [source]
        for d in range(1, hops + 1):
            reached = sorted({k for u in frontier for k in neighbours[u] if k not in distance})
            for k in reached:
                distance[k] = d
            for k in reached:
                sender = min(u for u in neighbours[k] if distance.get(u) == d - 1)
                sent[sender] += 1
            frontier = reached
    return sent


@pytest.mark.parametrize("make", [lambda: graphs.line(6), lambda: graphs.star(5),
                                  lambda: graphs.ring(7), lambda: graphs.grid(3, 4),
                                  lambda: graphs.random_geometric(15, 0.4, seed=2)])
def test_relay_counts_match_a_link_by_link_simulation(make):
    graph = make()
    for hops in range(4):
        sent = graph.relay_counts(hops)
        np.testing.assert_array_equal(sent, _relay_by_simulation(graph, hops))
        # Each agent receives each number of its ball once: the totals agree.
        assert sent.sum() == (graph.neighbourhoods(hops).sizes - 1).sum()
