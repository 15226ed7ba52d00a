(** * One closed loop for every guarded body: a point or a capsule, each a set of end rows.

    The code's rows per (body, box) pair (qpsafe/barriers/capsule.py, keepout.py): each tick the
    code picks ONE supporting plane (n, h) of the box and writes one row per end point e of the
    body against it, g = -n.J_e, d = n.e - h, each row taking its own branch of Loop.v's decision
    tree.  A capsule [a, c] has two ends against the witness plane of the tick (n the outward unit
    normal at the witness w = lerp a c t, h = n.w - sigma): the row of a is capsule_g n 0 Ja Jb with
    d = sigma - t n.u, the row of c is capsule_g n 1 Ja Jb with d = sigma + (1 - t) n.u, u = c - a
    ([capsule_end_rows], [capsule_end_d]).  A point (a ball) has one end, its row on the face of
    largest perceived distance.  No turn term arises: both ends are held against the same plane,
    and the next tick's body distance is bounded by this plane at the ends.

    Section [BodyLoop], generic over the ends: P e k, P' e k are end e's true distances to tick k's
    plane at ticks k and k + 1, X k the body's true distance (sigma, or the point's max-face
    distance).  Two geometric facts carry the switching: [level] (every end is within c of the
    body's distance: c = rho + Zp + Zs for a capsule, [capsule_level], [capsule_level_perceived],
    [capsule_level_positions]; c = 2Z for a point, [point_level]) and [next] (the next body distance
    is at least one end's next distance to this tick's plane: [capsule_next], [point_next]).
    - [body_closed_loop]: X k - r >= min(X 0 - r, margin - (Ee + gamma Z + (1 - gamma) c)/gamma)
      - W_k (Ee + c), W_k the ticks with a weak or stop end row, at every k before which the body
      stayed clear; [body_never_crosses]: W_k = 0, and then it stays clear on every tick.
    The geometric and physical hypotheses are asked only while the body is clear (r <= X k): apart
    from the box.  Touching or inside it (segment_box's linear programme, D <= 1 nm) the code writes
    recovery's rows (each end at its own normal, the witness point) and nothing here is claimed.
    - [body_ask_closed_loop], [body_ask_met]: recovery's ask, a weak tick's loss
      max(0, ee_j + c - A_j), ee_j its motion bound, A_j its weak end rows' least move away. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From QPSafe Require Import Constants Monitor Invariance Errors Fallback Safety Sampling Budget Reach Loop Capsule.
Import ListNotations.
Open Scope R_scope.

Section BodyLoop.

Variable End : Type.
Variable ends : list End.
Variable choice : Z -> bool.
Variables gamma margin r : R.
Local Notation m := (margin + r).
(** Per end e and tick k: its row's coefficients, perceived and clamped d, branch. *)
Variables (g : End -> nat -> list R) (dhat dc : End -> nat -> R) (br : End -> nat -> Branch).
(** Per tick, shared by the rows: the command, dt, the rows' dt, the fallback's data (Loop.v). *)
Variables (qd : nat -> list R) (dt dtr : nat -> R) (rows : nat -> list FRow) (xq cands : nat -> list R).
(** The truth: end e's distance to tick k's plane at tick k (P) and k + 1 (P'); the body's
    distance X; the body-level weak flag; the error bounds and the level slack c. *)
Variables (P P' : End -> nat -> R) (X : nat -> R) (wk : nat -> bool) (Ee Z c : R).

Hypothesis gamma_pos : 0 < gamma <= 1.
(** Code (qpsafe.monitor.row_dt, clamp_distance; qpmode's decision tree, per end row, as Loop.v): *)
Hypothesis dt_rule : forall k, 0 <= dt k <= dtr k.
Hypothesis recovery_dt : forall k e, In e ends -> br e k = BProven \/ br e k = BWeak -> dtr k = dt k.
Hypothesis clamp : forall k e, In e ends -> proven_b (br e k) = true -> dc e k <= dhat e k.
Hypothesis tick : forall k e, In e ends -> code_tick choice gamma m (g e) qd (dc e) dtr (br e) rows xq cands k.
(** Code: the body's tick counts as weak when any of its end rows took a weak or stop branch. *)
Hypothesis weak_flag : forall k e, In e ends -> proven_b (br e k) = false -> wk k = true.

(** End e's exact linear approach on tick k (Loop.v's [approach] of its row). *)
Definition approach_e (e : End) (k : nat) : R := approach (g e) qd dt k.

(** Physical: each end's one-tick motion against its row's linear prediction (Ee: linearisation,
    gradient, tracking errors, as Loop.v). *)
Hypothesis motion : forall k e, In e ends -> r <= X k -> Rabs (P' e k - (P e k - approach_e e k)) <= Ee.
(** Physical: the percept error of each end's plane distance. *)
Hypothesis percept : forall k e, In e ends -> Rabs (dhat e k - P e k) <= Z.
(** Geometry: every end's plane distance is at least the body's distance less c — while the body
    is clear (r <= X k): apart from the box the code's rows are the ends against one supporting
    plane; touching or inside it (segment_box's linear programme) its rows are recovery's and none
    of [motion], [level], [next] is claimed.  The code chooses by the perceived D: clear implies the
    plane rows when the ends' percept error is below r - 1 nm (with [sensing] it is 0; r >= 4 cm). *)
Hypothesis level : forall k e, In e ends -> r <= X k -> X k - c <= P e k.
(** Geometry (the switching argument): the next body distance is at least one end's distance to
    THIS tick's plane after the step. *)
Hypothesis next : forall k, r <= X k -> exists e, In e ends /\ P' e k <= X (S k).
(** Geometry: the slack is a slack. *)
Hypothesis c_nonneg : 0 <= c.
(** Budget, against the margin alone. *)
Hypothesis budget : Ee + gamma * Z + (1 - gamma) * c <= gamma * margin.

Lemma end_proven_row (k : nat) (e : End) :
  In e ends -> proven_b (br e k) = true -> approach_e e k <= gamma * (dhat e k - m).
Proof.
  intros He Hb. exact (proven_branch_row choice gamma margin r (g e) qd (dhat e) (dc e) dt dtr (br e)
    rows xq cands gamma_pos dt_rule (fun k => recovery_dt k e He) (fun k => clamp k e He)
    (fun k => tick k e He) k Hb).
Qed.

Lemma end_weak_row (k : nat) (e : End) : In e ends -> proven_b (br e k) = false -> approach_e e k <= 0.
Proof.
  intros He Hb. exact (weak_branch_row choice gamma margin r (g e) qd (dc e) dt dtr (br e)
    rows xq cands (fun k => recovery_dt k e He) (fun k => tick k e He) k Hb).
Qed.

Lemma body_errors_nonneg : r <= X O -> 0 <= Ee.
Proof.
  intros H0. destruct (next O H0) as (e & He & _). pose proof (motion O e He H0).
  pose proof (Rabs_pos (P' e O - (P e O - approach_e e O))). lra.
Qed.

Definition body_floor : R := margin - (Ee + gamma * Z + (1 - gamma) * c) / gamma.

Lemma body_floor_nonneg : 0 <= body_floor.
Proof.
  unfold body_floor. assert ((Ee + gamma * Z + (1 - gamma) * c) / gamma <= margin).
  { apply Rmult_le_reg_l with gamma; [lra|].
    replace (gamma * ((Ee + gamma * Z + (1 - gamma) * c) / gamma)) with (Ee + gamma * Z + (1 - gamma) * c)
      by (field; lra). lra. }
  lra.
Qed.

(** A proven end row keeps any bound B <= floor: P' - r - L >= (1 - gamma)(X - r - L). *)
Lemma proven_end_step (k : nat) (e : End) (B : R) :
  In e ends -> proven_b (br e k) = true -> B <= body_floor -> r <= X k -> B <= X k - r -> B <= P' e k - r.
Proof.
  intros He Hb HB Hr HX.
  pose proof (end_proven_row k e He Hb) as Hrow.
  pose proof (motion k e He Hr) as Hm. apply abs_le_inv in Hm.
  pose proof (percept k e He) as Hp. apply abs_le_inv in Hp.
  pose proof (level k e He Hr) as Hl.
  assert (HLg : gamma * body_floor = gamma * margin - (Ee + gamma * Z + (1 - gamma) * c))
    by (unfold body_floor; field; lra).
  assert (gamma * (dhat e k - P e k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
  assert ((1 - gamma) * (X k - c) <= (1 - gamma) * P e k) by (apply Rmult_le_compat_l; lra).
  assert (Step : P' e k - r - body_floor >= (1 - gamma) * (X k - r - body_floor)) by nra.
  assert ((1 - gamma) * (X k - r - body_floor) >= (1 - gamma) * (B - body_floor)) by nra.
  assert (0 <= gamma * (body_floor - B)) by (apply Rmult_le_pos; lra).
  nra.
Qed.

(** A weak or stop end row with motion bound ee and move away >= A loses max(0, ee + c - A). *)
Lemma weak_end_step (k : nat) (e : End) (B ee A : R) :
  Rabs (P' e k - (P e k - approach_e e k)) <= ee -> A <= - approach_e e k ->
  In e ends -> r <= X k -> B <= X k - r -> B - Rmax 0 (ee + c - A) <= P' e k - r.
Proof.
  intros Hm HA He Hr HX. apply abs_le_inv in Hm. pose proof (level k e He Hr).
  pose proof (Rmax_r 0 (ee + c - A)). lra.
Qed.

(** W k: the ticks j < k with a weak or stop end row; the ask's loss over them. *)
Fixpoint body_weak_count (k : nat) : R :=
  match k with O => 0 | S j => body_weak_count j + (if wk j then 1 else 0) end.

Fixpoint body_ask_loss (ee A : nat -> R) (k : nat) : R :=
  match k with
  | O => 0
  | S j => body_ask_loss ee A j + (if wk j then Rmax 0 (ee j + c - A j) else 0)
  end.

Lemma body_ask_loss_nonneg (ee A : nat -> R) (k : nat) : 0 <= body_ask_loss ee A k.
Proof.
  induction k as [|k IH]; simpl; [lra|]. destruct (wk k); [|lra].
  pose proof (Rmax_l 0 (ee k + c - A k)). lra.
Qed.

(** Recovery's ask: each tick's own motion bound ee k on the weak end rows, A k their least move
    away; the proven end rows keep [motion]'s Ee and the budget, on every tick.  The bound holds
    at every tick k before which the body stayed clear (r <= X j for j < k): a weak tick may take it
    into the box, where the code's rows are recovery's and this theorem says nothing more. *)
Theorem body_ask_closed_loop (ee A : nat -> R) :
  (forall k e, In e ends -> r <= X k -> Rabs (P' e k - (P e k - approach_e e k)) <= ee k) ->
  (forall k e, In e ends -> proven_b (br e k) = false -> A k <= - approach_e e k) ->
  r <= X O -> forall k, (forall j, (j < k)%nat -> r <= X j) ->
  Rmin (X O - r) body_floor - body_ask_loss ee A k <= X k - r.
Proof.
  intros Hee HA H0 k. pose proof body_floor_nonneg as HL.
  induction k as [|k IH]; intros Hclear.
  - simpl. pose proof (Rmin_l (X O - r) body_floor). lra.
  - simpl. set (B := Rmin (X O - r) body_floor - body_ask_loss ee A k) in *.
    assert (IH' : B <= X k - r) by (apply IH; intros j Hj; apply Hclear; lia).
    assert (Hr : r <= X k) by (apply Hclear; lia).
    assert (HB : B <= body_floor).
    { unfold B. pose proof (Rmin_r (X O - r) body_floor). pose proof (body_ask_loss_nonneg ee A k). lra. }
    assert (HBdef : B = Rmin (X O - r) body_floor - body_ask_loss ee A k) by reflexivity.
    destruct (next k Hr) as (e & He & Hn).
    destruct (proven_b (br e k)) eqn:Hb.
    + pose proof (proven_end_step k e B He Hb HB Hr IH').
      destruct (wk k); [pose proof (Rmax_l 0 (ee k + c - A k))|]; lra.
    + rewrite (weak_flag k e He Hb).
      pose proof (weak_end_step k e B (ee k) (A k) (Hee k e He Hr) (HA k e He Hb) He Hr IH'). lra.
Qed.

Corollary body_ask_met (ee A : nat -> R) (A0 : R) (k : nat) :
  0 <= A0 -> (forall j, (j < k)%nat -> wk j = true -> ee j - A j <= A0) ->
  body_ask_loss ee A k <= body_weak_count k * (A0 + c).
Proof.
  intros HA0. induction k as [|k IH]; intros Hmet; simpl; [lra|].
  assert (IH' : body_ask_loss ee A k <= body_weak_count k * (A0 + c))
    by (apply IH; intros j Hj; apply Hmet; lia).
  destruct (wk k) eqn:Hw; [|lra].
  pose proof (Hmet k ltac:(lia) Hw).
  assert (Rmax 0 (ee k + c - A k) <= A0 + c) by (apply Rmax_lub; lra). lra.
Qed.

(** The uniform Ee, and a weak row's move away >= 0 (Loop.v [weak_branch_row]). *)
Theorem body_closed_loop : r <= X O -> forall k, (forall j, (j < k)%nat -> r <= X j) ->
  Rmin (X O - r) body_floor - body_weak_count k * (Ee + c) <= X k - r.
Proof.
  intros H0 k Hclear. pose proof (body_errors_nonneg H0).
  pose proof (body_ask_closed_loop (fun _ => Ee) (fun _ => 0) motion
    (fun k e He Hb => ltac:(pose proof (end_weak_row k e He Hb); lra)) H0 k Hclear) as L.
  pose proof (body_ask_met (fun _ => Ee) (fun _ => 0) Ee k ltac:(lra) (fun j _ _ => ltac:(lra))). lra.
Qed.

(** No weak or stop end row on any tick: the body stays clear on every tick, by at least
    min(X 0 - r, floor) >= 0 (so [motion], [level], [next] are only ever needed apart from the box). *)
Corollary body_never_crosses : r <= X O -> (forall k, wk k = false) -> forall k,
  0 <= Rmin (X O - r) body_floor /\ Rmin (X O - r) body_floor <= X k - r.
Proof.
  intros H0 Hall. pose proof body_floor_nonneg as HL.
  assert (H0' : 0 <= Rmin (X O - r) body_floor) by (apply Rmin_glb; lra).
  assert (Hw : forall k, body_weak_count k = 0).
  { induction k as [|k IH]; simpl; [reflexivity|]. rewrite (Hall k). lra. }
  assert (Hc : forall k, forall j, (j <= k)%nat -> r <= X j).
  { induction k as [|k IH]; intros j Hj.
    - replace j with O by lia. exact H0.
    - destruct (Nat.eq_dec j (S k)) as [->|Hne]; [|apply IH; lia].
      pose proof (body_closed_loop H0 (S k) (fun i Hi => IH i ltac:(lia))) as L.
      rewrite Hw in L. lra. }
  intros k. split; [exact H0'|].
  pose proof (body_closed_loop H0 k (fun j Hj => Hc k j ltac:(lia))) as L. rewrite Hw in L. lra.
Qed.


End BodyLoop.

(** ** The capsule's ends (End := bool: false the end a, true the end c) *)

Definition cap_end (a c : V3) (e : bool) : V3 := if e then c else a.

(** [next]: this tick's plane at the next tick's ends bounds the next segment distance. *)
Lemma capsule_next (bx : Box) (n : V3) (h : R) (a' c' : V3) (s' : R) :
  box_ok bx -> vnorm n <= 1 -> plane_below bx n h -> seg_min bx a' c' s' ->
  Rmin (dot n a' - h) (dot n c' - h) <= s' /\
  exists e, In e [false; true] /\ dot n (cap_end a' c' e) - h <= s'.
Proof.
  intros Hb Hn Hp Hs. pose proof (capsule_plane_bound bx n h a' c' s' Hb Hn Hp Hs) as H.
  split; [exact H|]. unfold Rmin in H. destruct (Rle_dec _ _).
  - exists false. simpl. auto.
  - exists true. simpl. auto.
Qed.

(** [level]: at a witness (t, rho-optimal along the segment) both ends are within rho of sigma. *)
Lemma capsule_level (n a c : V3) (h t rho sig : R) :
  0 <= t <= 1 -> sig = dot n (lerp a c t) - h ->
  (forall s, 0 <= s <= 1 -> - rho <= (s - t) * dot n (vsub c a)) ->
  sig - rho <= dot n a - h /\ sig - rho <= dot n c - h.
Proof.
  intros Ht Hs Hopt. pose proof (Hopt 0 ltac:(lra)). pose proof (Hopt 1 ltac:(lra)).
  rewrite lerp_dot in Hs. pose proof (dot_vsub n c a). split; nra.
Qed.

(** The plane is the witness plane of the PERCEIVED ends: the true ends within Zp of them along
    n, the true sigma within Zs of the perceived one: c = rho + Zp + Zs. *)
Lemma capsule_level_perceived (n a c ah ch : V3) (h t rho sig sigh Zp Zs : R) :
  0 <= t <= 1 -> sigh = dot n (lerp ah ch t) - h ->
  (forall s, 0 <= s <= 1 -> - rho <= (s - t) * dot n (vsub ch ah)) ->
  Rabs (dot n (vsub a ah)) <= Zp -> Rabs (dot n (vsub c ch)) <= Zp -> Rabs (sigh - sig) <= Zs ->
  sig - (rho + Zp + Zs) <= dot n a - h /\ sig - (rho + Zp + Zs) <= dot n c - h.
Proof.
  intros Ht Hs Hopt Ha Hc Hz. destruct (capsule_level n ah ch h t rho sigh Ht Hs Hopt).
  rewrite <- dot_vsub in Ha, Hc. apply abs_le_inv in Ha, Hc, Hz. lra.
Qed.

(** The same from position errors: both perceived ends within Zx of the true ones, |n| <= 1
    (Capsule.v [seg_min_lipschitz], Reach.v [cauchy_schwarz]): c = rho + 2 Zx. *)
Lemma capsule_level_positions (bx : Box) (n a c ah ch : V3) (h t rho sig sigh Zx : R) :
  box_ok bx -> vnorm n <= 1 -> seg_min bx a c sig -> seg_min bx ah ch sigh ->
  0 <= t <= 1 -> sigh = dot n (lerp ah ch t) - h ->
  (forall s, 0 <= s <= 1 -> - rho <= (s - t) * dot n (vsub ch ah)) ->
  vnorm (vsub a ah) <= Zx -> vnorm (vsub c ch) <= Zx ->
  sig - (rho + 2 * Zx) <= dot n a - h /\ sig - (rho + 2 * Zx) <= dot n c - h.
Proof.
  intros Hb Hn Hs Hsh Ht Hw Hopt Ha Hc.
  assert (Hp : forall u, vnorm u <= Zx -> Rabs (dot n u) <= Zx).
  { intros u Hu. pose proof (cauchy_schwarz n u). pose proof (vnorm_nonneg n). pose proof (vnorm_nonneg u).
    assert (vnorm n * vnorm u <= 1 * Zx) by (apply Rmult_le_compat; lra). lra. }
  pose proof (seg_min_lipschitz bx a c ah ch sig sigh Hb Hs Hsh) as L.
  assert (Rabs (sigh - sig) <= Zx).
  { rewrite Rabs_minus_sym. eapply Rle_trans; [exact L|]. apply Rmax_lub; lra. }
  replace (rho + 2 * Zx) with (rho + Zx + Zx) by ring.
  exact (capsule_level_perceived n a c ah ch h t rho sig sigh Zx Zx Ht Hw Hopt (Hp _ Ha) (Hp _ Hc) H).
Qed.

(** The code's two end rows against the witness plane: capsule_g at t = 0 and t = 1, each the
    end point's row (approach -dt n.(J_e qdot)); their d is the end's plane distance. *)
Lemma capsule_end_rows (n : nat -> V3) (Ja Jb : nat -> list V3) (qd : nat -> list R) (dt : nat -> R) (k : nat) :
  length (Ja k) = length (Jb k) ->
  approach (fun k => capsule_g (n k) 0 (Ja k) (Jb k)) qd dt k = - dt k * dot (n k) (jv (Ja k) (qd k)) /\
  approach (fun k => capsule_g (n k) 1 (Ja k) (Jb k)) qd dt k = - dt k * dot (n k) (jv (Jb k) (qd k)).
Proof.
  intros Hl. unfold approach. rewrite !capsule_g_approach by exact Hl. rewrite lerp_0, lerp_1.
  split; ring.
Qed.

Lemma capsule_end_d (n a c : V3) (h t sig : R) :
  sig = dot n (lerp a c t) - h ->
  sig - t * dot n (vsub c a) = dot n a - h /\ sig + (1 - t) * dot n (vsub c a) = dot n c - h.
Proof. intros Hs. rewrite lerp_dot in Hs. pose proof (dot_vsub n c a). split; lra. Qed.

(** ** The point's one end (End := unit): its row on the face of largest perceived distance *)

(** [level] with c = 2Z: the chosen face's true distance is within 2Z of the true max face. *)
Lemma point_level (Face : Type) (faces : list Face) (dist dhat : Face -> R) (fc : Face) (X Z : R) :
  (exists f, In f faces /\ X = dist f) -> In fc faces -> (forall f, In f faces -> dhat f <= dhat fc) ->
  (forall f, In f faces -> Rabs (dhat f - dist f) <= Z) -> X - 2 * Z <= dist fc.
Proof.
  intros (f & Hf & HX) Hc Hmax Hp. rewrite HX.
  pose proof (perceived_argmax (dist fc) (dhat fc) (dist f) (dhat f) Z (Hp fc Hc) (Hp f Hf) (Hmax f Hf)). lra.
Qed.

(** [next]: the next true max-face distance is at least this tick's chosen face's next distance. *)
Lemma point_next (Face : Type) (faces : list Face) (dist' : Face -> R) (fc : Face) (X' : R) :
  (forall f, In f faces -> dist' f <= X') -> In fc faces -> exists e : unit, In e [tt] /\ dist' fc <= X'.
Proof. intros Hb Hc. exists tt. split; [left; reflexivity | exact (Hb fc Hc)]. Qed.
