(** * Recovery's weak ticks: their own progress bound; face switching over the decision tree.

    Loop.v's [decision_tree_closed_loop] charges every weak or stop tick the whole error Ee: a weak
    row (recovery's d := m, g.qdot.dt <= -eps) only promises no approach.  The code's recovery
    asks every violated face row to move away by at least its tick's linearisation bound
    (qpsafe.qpmode.QPMode._recovery, step 3): that move away, away k = -(sum g_i qdot_i) dt >= 0,
    is progress the theorem can count.

    - [weak_tick_progress]: a weak or stop tick moves the clearance by at least away k - Ee.
    - [decision_tree_progress]: clearance_k >= min(c_0, margin - Et/gamma) - L_k with
      L_k = sum over the weak ticks j < k of max(0, Ee - away j) ([weak_loss]); [weak_loss_le_count]:
      L_k <= W_k Ee, so this refines Loop.v's bound, and a weak tick moving away by at least Ee
      costs nothing.
    - [recovery_climbs]: over weak ticks that each move away by at least A, the clearance rises by
      at least A - Ee per tick: out of a region in ceil(depth / (A - Ee)) ticks when A > Ee.
    - [switching_decision_tree], [switching_never_crosses]: a keep-out face re-chosen every tick on
      perceived distances (Loop.v [switching_closed_loop]) over the whole decision tree, weak ticks
      included: X_k - r >= min(X_0 - r, margin - (Ee + (2 - gamma) Z)/gamma) - sum over weak ticks of
      max(0, Ee + 2Z - away j), X the true max-face distance.
    - [weak_ask_progress], [weak_ask_met], [decision_tree_ask_progress], [ask_loss_met]: the code's
      ask (each violated face row moves away by at least its tick's own linearisation bound e k =
      K |Delta_k|^2 / 2): a tick meeting it loses at most E_grad + E_track, and the closed loop
      charges each weak tick only max(0, e j + E_grad + E_track - away j).
    - [ask_scale_meets_ask], [ask_climb_mono], [ask_scale_best]: the scale the code takes for a
      command (qpsafe.qpmode.ask_scale, s <= min(1, a / (2 e))) meets that ask twice over and has
      the largest climb s a - s^2 e.  A weak tick where no command meets the ask (the best
      away-motion) is bounded by [weak_tick_progress] / [decision_tree_progress]. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From QPSafe Require Import Constants Monitor Invariance Errors Fallback Safety Loop.
Import ListNotations.
Open Scope R_scope.

Lemma Rmax_0_ge (x : R) : x <= Rmax 0 x.
Proof. apply Rmax_r. Qed.

Lemma Rmax_0_nonneg (x : R) : 0 <= Rmax 0 x.
Proof. apply Rmax_l. Qed.

(** ** One face row: the weak ticks' progress *)
Section WeakProgress.

Variable choice : Z -> bool.
Variables gamma margin r : R.
Local Notation m := (margin + r).
Variables (g qd : nat -> list R) (dhat dc dt dtr : nat -> R).
Variables (D Dpred a_true : nat -> R) (E_lin E_grad E_track Z : R).
Variable br : nat -> Branch.
Variables (rows : nat -> list FRow) (xq : nat -> list R) (cands : nat -> list R).

(** Loop.v's hypotheses, unchanged. *)
Hypothesis gamma_pos : 0 < gamma <= 1.
Hypothesis linearisation : forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error :
  forall k, Rabs (a_true k - dot_ex 0 (combine (g k) (qd k)) * dt k) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin.
Hypothesis dt_rule : forall k, 0 <= dt k <= dtr k.
Hypothesis recovery_dt : forall k, br k = BProven \/ br k = BWeak -> dtr k = dt k.
Hypothesis clamp : forall k, proven_b (br k) = true -> dc k <= dhat k.
Hypothesis tick : forall k, code_tick choice gamma m g qd dc dtr br rows xq cands k.

Local Notation Ee := (E_lin + E_grad + E_track).
Local Notation Et := (E_lin + E_grad + E_track + gamma * Z).

(** The tick's move away from the element, to first order (the negated exact row sum). *)
Definition away (k : nat) : R := - approach g qd dt k.

Lemma tick_error (k : nat) : Rabs ((D (S k) - r) - ((D k - r) - approach g qd dt k)) <= Ee.
Proof.
  pose proof (linearisation k) as H1. pose proof (gradient_error k) as H2. pose proof (tracking k) as H3.
  unfold approach. apply abs_le_inv in H1, H2, H3. apply abs_le. split; lra.
Qed.

Theorem weak_tick_progress (k : nat) :
  proven_b (br k) = false -> 0 <= away k /\ (D k - r) + away k - Ee <= D (S k) - r.
Proof.
  intros Hb. pose proof (weak_branch_row choice gamma margin r g qd dc dt dtr br rows xq cands
                           recovery_dt tick k Hb) as W.
  pose proof (tick_error k) as T. apply abs_le_inv in T. unfold away. split; lra.
Qed.

(** What the weak ticks before k may have cost, each max(0, e j + E_grad + E_track - its move
    away), for per-tick linearisation bounds e ([decision_tree_ask_progress]); L k = [weak_loss] k is
    it with the uniform E_lin, each weak tick max(0, Ee - its move away). *)
Fixpoint ask_loss (e : nat -> R) (k : nat) : R :=
  match k with
  | O => 0
  | S j => ask_loss e j + (if proven_b (br j) then 0 else Rmax 0 (e j + E_grad + E_track - away j))
  end.

Lemma ask_loss_nonneg (e : nat -> R) (k : nat) : 0 <= ask_loss e k.
Proof.
  induction k as [|k IH]; simpl; [lra|]. destruct (proven_b (br k)); [lra|].
  pose proof (Rmax_0_nonneg (e k + E_grad + E_track - away k)). lra.
Qed.

Definition weak_loss (k : nat) : R := ask_loss (fun _ => E_lin) k.

Definition progress_floor : R := margin - Et / gamma.

Lemma progress_floor_nonneg : 0 <= progress_floor.
Proof.
  unfold progress_floor. assert (Et / gamma <= margin).
  { apply Rmult_le_reg_l with gamma; [lra|]. replace (gamma * (Et / gamma)) with Et by (field; lra). lra. }
  lra.
Qed.

Lemma weak_loss_le_count (k : nat) : weak_loss k <= weak_count br k * Ee.
Proof.
  unfold weak_loss. induction k as [|k IH]; simpl; [lra|].
  destruct (proven_b (br k)) eqn:Hb; [lra|].
  destruct (weak_tick_progress k Hb) as [Ha _].
  assert (HEe : 0 <= Ee).
  { pose proof (tick_error k). pose proof (Rabs_pos ((D (S k) - r) - ((D k - r) - approach g qd dt k))). lra. }
  assert (Rmax 0 (Ee - away k) <= Ee) by (apply Rmax_lub; lra).
  lra.
Qed.

(** A run of weak ticks j, ..., j + l - 1, each moving away by at least A: the clearance climbs by
    at least A - Ee per tick. *)
Theorem recovery_climbs (j l : nat) (A : R) :
  (forall i, (i < l)%nat -> proven_b (br (j + i)) = false /\ A <= away (j + i)) ->
  (D j - r) + INR l * (A - Ee) <= D (j + l)%nat - r.
Proof.
  induction l as [|l IH]; intros Hrun.
  - rewrite Nat.add_0_r. simpl. lra.
  - rewrite S_INR. replace (j + S l)%nat with (S (j + l)) by lia.
    destruct (Hrun l ltac:(lia)) as [Hb HA].
    destruct (weak_tick_progress (j + l) Hb) as [_ P].
    assert (IH' : (D j - r) + INR l * (A - Ee) <= D (j + l)%nat - r) by (apply IH; intros i Hi; apply Hrun; lia).
    lra.
Qed.

(** ** The code's ask (qpsafe.qpmode.ask_scale, QPMode._recovery step 3)

    The code asks every violated face row of a weak tick to move away by at least the tick's own
    linearisation bound e k = K |Delta_k|^2 / 2 (Curvature.v [geometric_linearisation]; at most the
    uniform E_lin).  [weak_ask_progress]: a tick's clearance moves by at least away - e - (E_grad +
    E_track), e any bound on that tick's linearisation error; [weak_ask_met]: a weak tick meeting
    the ask (away >= e) loses at most E_grad + E_track; [decision_tree_ask_progress]: the closed
    loop charging each weak tick only max(0, e j + E_grad + E_track - away j) ([ask_loss]),
    [ask_loss_met]: at most W_k (E_grad + E_track) when every weak tick meets the ask. *)

Theorem weak_ask_progress (k : nat) (e : R) :
  Rabs (Dpred k - (D k - a_true k)) <= e ->
  (D k - r) + (away k - e) - (E_grad + E_track) <= D (S k) - r.
Proof.
  intros H1. pose proof (gradient_error k) as H2. pose proof (tracking k) as H3.
  unfold away, approach. apply abs_le_inv in H1, H2, H3. lra.
Qed.

Corollary weak_ask_met (k : nat) (e : R) :
  proven_b (br k) = false -> Rabs (Dpred k - (D k - a_true k)) <= e -> e <= away k ->
  0 <= away k /\ (D k - r) - (E_grad + E_track) <= D (S k) - r.
Proof.
  intros Hb H1 He. destruct (weak_tick_progress k Hb) as [Ha _].
  pose proof (weak_ask_progress k e H1). split; lra.
Qed.

Theorem decision_tree_ask_progress (e : nat -> R) :
  (forall k, Rabs (Dpred k - (D k - a_true k)) <= e k) -> r <= D O -> forall k,
  Rmin (D O - r) progress_floor - ask_loss e k <= D k - r.
Proof.
  intros He H0 k. pose proof progress_floor_nonneg as HL.
  induction k as [|k IH].
  - simpl. pose proof (Rmin_l (D O - r) progress_floor). lra.
  - simpl. set (B := Rmin (D O - r) progress_floor - ask_loss e k) in *.
    assert (HBdef : B = Rmin (D O - r) progress_floor - ask_loss e k) by reflexivity.
    assert (HB : B <= progress_floor).
    { pose proof (Rmin_r (D O - r) progress_floor). pose proof (ask_loss_nonneg e k). lra. }
    pose proof (tick_error k) as T. apply abs_le_inv in T.
    destruct (proven_b (br k)) eqn:Hb.
    + pose proof (proven_branch_row choice gamma margin r g qd dhat dc dt dtr br rows xq cands
                    gamma_pos dt_rule recovery_dt clamp tick k Hb) as Hrow.
      pose proof (percept k) as Hp. apply abs_le_inv in Hp.
      assert (Hg : gamma * (dhat k - D k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
      assert (HLg : gamma * progress_floor = gamma * margin - Et) by (unfold progress_floor; field; lra).
      assert (Step : D (S k) - r - progress_floor >= (1 - gamma) * (D k - r - progress_floor)) by nra.
      assert ((1 - gamma) * (D k - r - progress_floor) >= (1 - gamma) * (B - progress_floor)) by nra.
      assert (0 <= gamma * (progress_floor - B)) by (apply Rmult_le_pos; lra).
      assert ((1 - gamma) * (B - progress_floor) >= B - progress_floor) by nra.
      lra.
    + pose proof (weak_ask_progress k (e k) (He k)) as P.
      pose proof (Rmax_0_ge (e k + E_grad + E_track - away k)). lra.
Qed.

(** The same with the uniform E_lin: a weak tick loses at most max(0, Ee - its move away). *)
Theorem decision_tree_progress : r <= D O -> forall k,
  Rmin (D O - r) progress_floor - weak_loss k <= D k - r.
Proof. exact (decision_tree_ask_progress (fun _ => E_lin) linearisation). Qed.

Corollary ask_loss_met (e : nat -> R) (k : nat) :
  (forall j, (j < k)%nat -> proven_b (br j) = false -> e j <= away j) ->
  ask_loss e k <= weak_count br k * (E_grad + E_track).
Proof.
  assert (HE : 0 <= E_grad + E_track).
  { pose proof (gradient_error O) as H2. pose proof (tracking O) as H3.
    pose proof (Rabs_pos (a_true O - dot_ex 0 (combine (g O) (qd O)) * dt O)).
    pose proof (Rabs_pos (D (S O) - Dpred O)). lra. }
  induction k as [|k IH]; intros Hmet; simpl; [lra|].
  assert (IH' : ask_loss e k <= weak_count br k * (E_grad + E_track)) by (apply IH; intros j Hj; apply Hmet; lia).
  destruct (proven_b (br k)) eqn:Hb; [lra|].
  pose proof (Hmet k ltac:(lia) Hb) as Hk.
  assert (Rmax 0 (e k + E_grad + E_track - away k) <= E_grad + E_track) by (apply Rmax_lub; lra).
  lra.
Qed.

End WeakProgress.

(** ** The scale the code takes for a weak-tick command (qpsafe.qpmode.ask_scale)

    For a command v with slowest violated face row's move away a and linearisation bound e, the
    command s v moves that row away by s a and has the bound s^2 e (K |s v dt|^2 / 2).  The code
    takes s <= min(1, a / (2 e)) (the first of its ladder the monitor accepts).
    [ask_scale_meets_ask]: there s v moves away by at least twice its own bound;
    [ask_climb_mono]: the climb s a - s^2 e only grows with s up to a / (2 e) (so the ladder's
    first accepted s is its best); [ask_scale_best]: a / (2 e) has the largest climb of any s. *)

Lemma ask_scale_meets_ask (a e s : R) :
  0 <= e -> 0 <= s -> 2 * s * e <= a -> 2 * (s * s * e) <= s * a.
Proof. intros He Hs Ha. nra. Qed.

Lemma ask_climb_mono (a e t s : R) :
  0 <= e -> 0 <= t <= s -> 2 * s * e <= a -> t * a - t * t * e <= s * a - s * s * e.
Proof.
  intros He Ht Ha.
  assert (Hte : t * e <= s * e) by (apply Rmult_le_compat_r; lra).
  assert (0 <= (s - t) * (a - (s + t) * e)) by (apply Rmult_le_pos; lra).
  nra.
Qed.

Lemma ask_scale_best (a e t : R) :
  0 < e -> t * a - t * t * e <= (a / (2 * e)) * a - (a / (2 * e)) * (a / (2 * e)) * e.
Proof.
  intros He. set (s := a / (2 * e)).
  assert (Hs : a = 2 * e * s) by (unfold s; field; lra).
  pose proof (Rle_0_sqr (t - s)) as Hq. unfold Rsqr in Hq.
  assert (0 <= e * ((t - s) * (t - s))) by (apply Rmult_le_pos; lra).
  rewrite Hs. nra.
Qed.

(** ** A keep-out face re-chosen on perceived distances, over the decision tree, weak ticks included

    Loop.v [switching_closed_loop] assumes the chosen face's proven row on every tick.  Here each
    tick takes the decision tree's branches for the chosen face's row (gf k: its coefficients; the
    row's perceived distance is the chosen face's, dhat (c k) k); a weak tick's loss is
    max(0, Ee + 2Z - away k): the chosen face is within 2Z of the true max-face distance X. *)
Section SwitchingTree.

Variable choice : Z -> bool.
Variables gamma margin r : R.
Local Notation m := (margin + r).
Variable Face : Type.
Variables (faces : list Face) (dist dhat : Face -> nat -> R) (c : nat -> Face) (X : nat -> R).
Variables (gf qd : nat -> list R) (dc dt dtr : nat -> R).
Variable br : nat -> Branch.
Variables (rows : nat -> list FRow) (xq : nat -> list R) (cands : nat -> list R).
Variables (Ee Z : R).

Hypothesis gamma_pos : 0 < gamma <= 1.
(** The true max-face distance and the code's choice (Loop.v's Switching). *)
Hypothesis max_attained : forall k, exists f, In f faces /\ X k = dist f k.
Hypothesis max_bound : forall k f, In f faces -> dist f k <= X k.
Hypothesis chosen_in : forall k, In (c k) faces.
Hypothesis chosen_max : forall k f, In f faces -> dhat f k <= dhat (c k) k.
Hypothesis percept : forall k f, In f faces -> Rabs (dhat f k - dist f k) <= Z.
(** The chosen face's one-tick error against its row's exact linear part (Loop.v's Ee). *)
Hypothesis error : forall k, Rabs (dist (c k) (S k) - (dist (c k) k - approach gf qd dt k)) <= Ee.
Hypothesis budget : Ee + (2 - gamma) * Z <= gamma * margin.
(** The code, on the chosen face's row (as Loop.v's DecisionTree, the row's d the chosen face's). *)
Hypothesis dt_rule : forall k, 0 <= dt k <= dtr k.
Hypothesis recovery_dt : forall k, br k = BProven \/ br k = BWeak -> dtr k = dt k.
Hypothesis clamp : forall k, proven_b (br k) = true -> dc k <= dhat (c k) k.
Hypothesis tick : forall k, code_tick choice gamma m gf qd dc dtr br rows xq cands k.

Definition sw_away (k : nat) : R := - approach gf qd dt k.

Lemma percept_nonneg : 0 <= Z.
Proof.
  pose proof (percept O (c O) (chosen_in O)). pose proof (Rabs_pos (dhat (c O) O - dist (c O) O)). lra.
Qed.

Lemma switch_floor_nonneg : 0 <= switch_floor gamma margin Z Ee.
Proof.
  pose proof percept_nonneg. unfold switch_floor. assert ((Ee + (2 - gamma) * Z) / gamma <= margin).
  { apply Rmult_le_reg_l with gamma; [lra|].
    replace (gamma * ((Ee + (2 - gamma) * Z) / gamma)) with (Ee + (2 - gamma) * Z) by (field; lra). lra. }
  lra.
Qed.

Lemma chosen_within (k : nat) : X k <= dist (c k) k + 2 * Z.
Proof.
  destruct (max_attained k) as (f & Hf & HX). rewrite HX.
  apply (perceived_argmax (dist (c k) k) (dhat (c k) k) (dist f k) (dhat f k) Z).
  - apply percept, chosen_in.
  - apply percept, Hf.
  - apply chosen_max, Hf.
Qed.

(** Each tick's own error bound ee k on the chosen face's row (for the code's weak ticks: that
    tick's linearisation bound e k plus E_grad + E_track, as [decision_tree_ask_progress], i.e.
    recovery's ask); the proven ticks keep [error]'s uniform Ee and the budget.  A weak tick then
    loses only max(0, ee k + 2Z - away k) ([switching_ask_decision_tree]); when every weak tick
    moves away by at least ee k - A (A = E_grad + E_track where the ask e k <= away k is met), at
    most W_k (A + 2Z) in all ([switching_ask_met]).  With ee = Ee on every tick this is
    [switching_decision_tree]. *)
Fixpoint switch_ask_loss (ee : nat -> R) (k : nat) : R :=
  match k with
  | O => 0
  | S j => switch_ask_loss ee j + (if proven_b (br j) then 0 else Rmax 0 (ee j + 2 * Z - sw_away j))
  end.

Lemma switch_ask_loss_nonneg (ee : nat -> R) (k : nat) : 0 <= switch_ask_loss ee k.
Proof.
  induction k as [|k IH]; simpl; [lra|]. destruct (proven_b (br k)); [lra|].
  pose proof (Rmax_0_nonneg (ee k + 2 * Z - sw_away k)). lra.
Qed.

Theorem switching_ask_decision_tree (ee : nat -> R) :
  (forall k, Rabs (dist (c k) (S k) - (dist (c k) k - approach gf qd dt k)) <= ee k) ->
  r <= X O -> forall k,
  Rmin (X O - r) (switch_floor gamma margin Z Ee) - switch_ask_loss ee k <= X k - r.
Proof.
  intros Hee H0. pose proof percept_nonneg as HZ.
  set (L := switch_floor gamma margin Z Ee).
  assert (HL : 0 <= L) by apply switch_floor_nonneg.
  assert (HLg : gamma * L = gamma * margin - (Ee + (2 - gamma) * Z)) by (unfold L, switch_floor; field; lra).
  intros k. induction k as [|k IH].
  - simpl. pose proof (Rmin_l (X O - r) L). lra.
  - simpl. set (B := Rmin (X O - r) L - switch_ask_loss ee k) in *.
    assert (HBdef : B = Rmin (X O - r) L - switch_ask_loss ee k) by reflexivity.
    assert (HB : B <= L)
      by (pose proof (Rmin_r (X O - r) L); pose proof (switch_ask_loss_nonneg ee k); lra).
    pose proof (max_bound (S k) (c k) (chosen_in k)) as Hnext.
    pose proof (chosen_within k) as Hnear.
    destruct (proven_b (br k)) eqn:Hb.
    + pose proof (error k) as He. apply abs_le_inv in He.
      pose proof (proven_branch_row choice gamma margin r gf qd (fun k => dhat (c k) k) dc dt dtr br rows xq cands
                    gamma_pos dt_rule recovery_dt clamp tick k Hb) as Hrow. simpl in Hrow.
      pose proof (percept k (c k) (chosen_in k)) as Hp. apply abs_le_inv in Hp.
      assert (gamma * (dhat (c k) k - dist (c k) k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
      assert ((1 - gamma) * (X k) <= (1 - gamma) * (dist (c k) k + 2 * Z)) by (apply Rmult_le_compat_l; lra).
      assert (Step : X (S k) - r - L >= (1 - gamma) * (X k - r - L)) by nra.
      assert ((1 - gamma) * (X k - r - L) >= (1 - gamma) * (B - L)) by nra.
      assert (0 <= gamma * (L - B)) by (apply Rmult_le_pos; lra).
      assert ((1 - gamma) * (B - L) >= B - L) by nra.
      lra.
    + pose proof (Hee k) as He. apply abs_le_inv in He.
      pose proof (weak_branch_row choice gamma margin r gf qd dc dt dtr br rows xq cands
                    recovery_dt tick k Hb) as W.
      pose proof (Rmax_0_ge (ee k + 2 * Z - sw_away k)). unfold sw_away in *. lra.
Qed.

Corollary switching_ask_met (ee : nat -> R) (A : R) (k : nat) :
  0 <= A -> (forall j, (j < k)%nat -> proven_b (br j) = false -> ee j - sw_away j <= A) ->
  switch_ask_loss ee k <= weak_count br k * (A + 2 * Z).
Proof.
  intros HA. pose proof percept_nonneg as HZ.
  induction k as [|k IH]; intros Hmet; simpl; [lra|].
  assert (IH' : switch_ask_loss ee k <= weak_count br k * (A + 2 * Z))
    by (apply IH; intros j Hj; apply Hmet; lia).
  destruct (proven_b (br k)) eqn:Hb; [lra|].
  pose proof (Hmet k ltac:(lia) Hb) as Hk.
  assert (Rmax 0 (ee k + 2 * Z - sw_away k) <= A + 2 * Z) by (apply Rmax_lub; lra).
  lra.
Qed.

(** The uniform error Ee on every tick: a weak tick loses at most max(0, Ee + 2Z - away k). *)
Definition switch_loss (k : nat) : R := switch_ask_loss (fun _ => Ee) k.

Theorem switching_decision_tree : r <= X O -> forall k,
  Rmin (X O - r) (switch_floor gamma margin Z Ee) - switch_loss k <= X k - r.
Proof. exact (switching_ask_decision_tree (fun _ => Ee) error). Qed.

(** No weak or stop tick: the true max-face clearance never falls below
    min(X_0 - r, margin - (Ee + (2 - gamma) Z)/gamma) >= 0. *)
Corollary switching_never_crosses :
  r <= X O -> (forall k, proven_b (br k) = true) -> forall k,
  0 <= Rmin (X O - r) (switch_floor gamma margin Z Ee) /\
  Rmin (X O - r) (switch_floor gamma margin Z Ee) <= X k - r.
Proof.
  intros H0 Hall k. pose proof switch_floor_nonneg as HL.
  split; [apply Rmin_glb; lra|].
  pose proof (switching_decision_tree H0 k) as Hk.
  assert (Hw : switch_loss k = 0).
  { clear Hk. unfold switch_loss. induction k as [|k IH]; simpl; [reflexivity|]. rewrite (Hall k). lra. }
  rewrite Hw in Hk. lra.
Qed.

End SwitchingTree.
